"""Child processes of a run and their environment: ROS domain, discovery range, signals (no rclpy).

A run's processes meet on one ``ROS_DOMAIN_ID``. :func:`claim_domain` picks one that nobody on this
machine uses: no Fast DDS participant holds its ports and no other iocs process (run or test) has
claimed it (an ``flock`` on a file in the temp directory, released when the claim is closed or the
process dies), so two runs started at the same moment never share a domain.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

# iocs_agent.spin imports rclpy; tests/conftest.py imports this module before the ROS environment is set.
if TYPE_CHECKING:
    from iocs_agent.spin import StopSignals

_ROS_ERROR = re.compile(r'\[(ERROR|FATAL)\] \[[0-9.]+\] \[[^\]]*\]: (.*)')
_PYTHON_ERROR = re.compile(r'^([A-Za-z_.]*(Error|Exception)|[a-z-]+): .+')
MAX_DOMAIN_ID = 232  # Fast DDS ports 7400 + 250 d + ... must stay below 65536
_PORT_BASE, _DOMAIN_GAIN, _UNICAST_OFFSET, _PARTICIPANT_GAIN = 7400, 250, 10, 2
_PARTICIPANTS_PROBED = 120  # unicast discovery ports of participant ids 0..119 of a domain


class DomainError(RuntimeError):
    """No free ROS domain, or the asked one is in use."""


def participant_ports(domain_id: int) -> range:
    """UDP ports of the discovery (metatraffic unicast) sockets of a domain's participants (RTPS spec)."""
    first = _PORT_BASE + _DOMAIN_GAIN * domain_id + _UNICAST_OFFSET
    # The last domains' ranges would pass 65535: no participant can hold a port there.
    return range(first, min(first + _PARTICIPANT_GAIN * _PARTICIPANTS_PROBED, 65536), _PARTICIPANT_GAIN)


def _port_taken(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(('0.0.0.0', port))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def domain_has_participants(domain_id: int) -> bool:
    """Whether a DDS participant on this machine holds one of the domain's discovery ports."""
    return any(_port_taken(port) for port in participant_ports(domain_id))


def _lock_dir() -> Path:
    path = Path(tempfile.gettempdir()) / f'iocs-domains-{os.getuid()}'
    path.mkdir(mode=0o700, exist_ok=True)
    return path


class DomainClaim:
    """A ROS domain held by this process until :meth:`release` (or the process's end).

    Two locks per domain: the *reservation* (``<d>.lock``), which a process may take for its children
    (a test reserves a domain and starts ``iocs run --domain-id d``), and the *run* lock
    (``<d>.run.lock``), which only the one run on the domain holds.

    Attributes:
        domain_id: the domain.
        had_participants: DDS participants already held ports of this domain when it was claimed
            (only possible for a domain asked for by number).
    """

    def __init__(self, domain_id: int, fds: list[int], had_participants: bool = False) -> None:
        self.domain_id = domain_id
        self.had_participants = had_participants
        self._fds = fds

    def release(self) -> None:
        for fd in self._fds:
            os.close(fd)
        self._fds = []

    def _keep_first(self) -> DomainClaim:
        """Keep only the reservation (the run lock, taken to check the domain was free, is let go)."""
        for fd in self._fds[1:]:
            os.close(fd)
        self._fds = self._fds[:1]
        return self

    def __enter__(self) -> DomainClaim:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


def _try_lock(name: str) -> tuple[int | None, int | None]:
    """``(fd, None)`` when this call took the lock file ``name``, else ``(None, pid of the holder)``."""
    fd = os.open(_lock_dir() / name, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        try:
            holder = int(os.pread(fd, 32, 0).decode().strip() or -1)
        except ValueError:
            holder = -1
        os.close(fd)
        return None, holder
    os.ftruncate(fd, 0)
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    return fd, None


def _self_and_ancestors() -> set[int]:
    """This process's pid and its parents' (from /proc)."""
    out, pid = set(), os.getpid()
    while pid > 1 and pid not in out:
        out.add(pid)
        try:
            pid = int(Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            break
    return out


def _free_candidate(candidates: Iterable[int] | None, locks: tuple[str, ...]) -> DomainClaim:
    pool = list(range(1, MAX_DOMAIN_ID + 1) if candidates is None else candidates)
    random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(pool)
    for candidate in pool:
        fds = []
        for pattern in locks:
            fd, _holder = _try_lock(pattern.format(candidate))
            if fd is None:
                break
            fds.append(fd)
        if len(fds) == len(locks) and not domain_has_participants(candidate):
            return DomainClaim(candidate, fds)
        for fd in fds:
            os.close(fd)
    raise DomainError('no free ROS_DOMAIN_ID: every candidate has DDS participants or is claimed')


def reserve_domain(candidates: Iterable[int] | None = None) -> DomainClaim:
    """Reserve a free domain for runs this process or its children start with that domain's number
    (tests do this); no other process is given it while the reservation is held."""
    return _free_candidate(candidates, ('{}.lock', '{}.run.lock'))._keep_first()


def claim_domain(domain_id: int | None = None, candidates: Iterable[int] | None = None) -> DomainClaim:
    """Claim ``domain_id`` for a run, or a free domain among ``candidates`` (default 1..232, random order).

    A domain asked for by number is refused when another iocs run holds it, or when another process
    reserved it (a reservation of this process or of one of its parents, e.g. a test that reserved it
    for this run, is fine); DDS participants already on it are reported in
    :attr:`DomainClaim.had_participants` (the caller may have started its own nodes there). A domain
    picked here has none of these.

    Raises:
        DomainError: the asked domain is out of range or in use, or no candidate is free.
    """
    if domain_id is None:
        return _free_candidate(candidates, ('{}.lock', '{}.run.lock'))
    if not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise DomainError(f'ROS_DOMAIN_ID must be in 0..{MAX_DOMAIN_ID}, got {domain_id}')
    fds = []
    reservation, holder = _try_lock(f'{domain_id}.lock')
    if reservation is None and holder not in _self_and_ancestors():
        raise DomainError(f'ROS_DOMAIN_ID {domain_id} is in use by another iocs process on this machine '
                          f'(pid {holder}); leave --domain-id out to get a free one')
    if reservation is not None:
        fds.append(reservation)
    own, holder = _try_lock(f'{domain_id}.run.lock')
    if own is None:
        for fd in fds:
            os.close(fd)
        raise DomainError(f'ROS_DOMAIN_ID {domain_id} is in use by another iocs run on this machine '
                          f'(pid {holder}); leave --domain-id out to get a free one')
    fds.append(own)
    return DomainClaim(domain_id, fds, domain_has_participants(domain_id))


#: Fast DDS's transport and discovery settings that a run sets for its processes or else clears: the
#: profile file (under both names Fast DDS reads), the discovery server, the built-in transports.
FASTDDS_KEYS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE', 'ROS_DISCOVERY_SERVER',
                'FASTDDS_BUILTIN_TRANSPORTS')


def participant_environment(env: dict[str, str]) -> dict[str, str]:
    """What a participant of a run needs of the run's environment ``env``: range, domain, Fast DDS keys."""
    return {k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', *FASTDDS_KEYS) if k in env}


def ros_environment(domain_id: int, discovery_range: str = 'LOCALHOST',
                    base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of every ROS process of a run (a copy; ``os.environ`` is not changed)."""
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    env['PYTHONUNBUFFERED'] = '1'
    return env


DISCOVERY_RANGES = ('LOCALHOST', 'SUBNET', 'OFF', 'SYSTEM_DEFAULT')
_SIOCGIFADDR = 0x8915
_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by iocs: DDS discovery and data on {interface} ({address}) only, UDPv4, no shared memory. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>iocs_{interface}</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>{address}</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="iocs_{interface}" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>iocs_{interface}</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def interface_address(interface: str) -> str:
    """The IPv4 address of a network interface of this machine (in this network namespace).

    Raises:
        ValueError: no such interface, or it has no IPv4 address; the message lists the interfaces.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            packed = fcntl.ioctl(sock.fileno(), _SIOCGIFADDR, interface.encode()[:15].ljust(256, b'\0'))
        except OSError:
            known = ', '.join(name for _index, name in socket.if_nameindex())
            raise ValueError(f'network interface {interface!r} does not exist or has no IPv4 address '
                             f'(interfaces here: {known})') from None
    return socket.inet_ntoa(packed[20:24])


@dataclass(frozen=True)
class Discovery:
    """How the ROS processes of a run find each other, and where their traffic may go.

    Attributes:
        range: ``ROS_AUTOMATIC_DISCOVERY_RANGE``; LOCALHOST (the default) keeps everything on this machine.
        interface: only this network interface carries discovery and data (UDPv4 on its address,
            no shared memory); implies range SUBNET on that interface alone.
        server: ``address:port`` of a Fast DDS discovery server (``fastdds discovery -i 0 -l ADDRESS -p
            PORT``): participants find each other through it, without multicast.
        udp_only: no shared memory between the processes of one machine (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``),
            so that every message is a UDP packet (network namespaces on one machine).
    """

    range: str = 'LOCALHOST'
    interface: str = ''
    server: str = ''
    udp_only: bool = False

    def __post_init__(self) -> None:
        if self.range not in DISCOVERY_RANGES:
            raise ValueError(f'discovery range must be one of {", ".join(DISCOVERY_RANGES)}, got {self.range!r}')
        if self.server and ':' not in self.server:
            raise ValueError(f'a discovery server is ADDRESS:PORT (e.g. 192.168.1.10:11811), got {self.server!r}')

    @property
    def effective_range(self) -> str:
        """The range the processes get: SUBNET when an interface or a server on another address than the
        loopback is named (else LOCALHOST would confine them to this machine)."""
        beyond = self.interface or (self.server and not self.server.startswith('127.'))
        return 'SUBNET' if beyond and self.range == 'LOCALHOST' else self.range

    def describe(self) -> str:
        parts = [f'discovery range {self.effective_range}']
        if self.interface:
            parts.append(f'interface {self.interface} ({interface_address(self.interface)}) only')
        if self.server:
            parts.append(f'discovery server {self.server}')
        if self.udp_only and not self.interface:
            parts.append('UDP only')
        return ', '.join(parts)

    def environment(self, domain_id: int, profile_dir: Path, base: dict[str, str] | None = None) -> dict[str, str]:
        """The environment of a run's processes; an interface's Fast DDS profile is written to ``profile_dir``.

        Raises:
            ValueError: the interface does not exist or has no IPv4 address.
        """
        env = ros_environment(domain_id, self.effective_range, base)
        for key in FASTDDS_KEYS:
            env.pop(key, None)
        if self.interface:
            profile = Path(profile_dir) / f'fastdds-{self.interface}.xml'
            profile.write_text(_PROFILE.format(interface=self.interface, address=interface_address(self.interface)))
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(profile.resolve())
        elif self.udp_only:
            env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
        if self.server:
            env['ROS_DISCOVERY_SERVER'] = self.server
        return env


def node_argv(module: str, params_file: Path, namespace: str = '/', args: Sequence[str] = ()) -> list[str]:
    """The command line of a node process: ``python -m module`` with its own ``args``, the run's params.yaml
    and namespace."""
    argv = [sys.executable, '-m', module, *args, '--ros-args', '--params-file', str(params_file)]
    if namespace != '/':
        argv += ['-r', f'__ns:={namespace}']
    return argv


@contextlib.contextmanager
def scoped_environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the block only (e.g. while rclpy reads them in ``init``)."""
    old = {key: os.environ.get(key) for key in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in old.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _die_with_parent() -> None:
    """In the child: get SIGTERM if the parent dies, even by SIGKILL (Linux), and take SIGINT."""
    try:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass
    # A parent started as a background job may ignore SIGINT; its children must not inherit that.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Child:
    """One child process, its log file and how to end it."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log_path: Path) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self.log = log_path.open('wb')
        self._read_offset = 0
        self._partial = b''
        self.proc = subprocess.Popen(argv, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_die_with_parent)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, lines: int = 15) -> str:
        try:
            return '\n'.join(self.log_path.read_text(errors='replace').splitlines()[-lines:])
        except OSError:
            return ''

    def new_error_lines(self, limit: int = 5) -> list[str]:
        """Error lines written to the log since the last call (ROS ERROR/FATAL, a Python exception's
        last line, a program's ``prog: message``), at most ``limit``, without timestamps."""
        try:
            with self.log_path.open('rb') as f:
                f.seek(self._read_offset)
                data = f.read(1 << 20)
        except OSError:
            return []
        self._read_offset += len(data)
        lines = (self._partial + data).split(b'\n')
        self._partial = lines.pop()
        out: list[str] = []
        for raw in lines:
            line = raw.decode(errors='replace').rstrip()
            ros = _ROS_ERROR.search(line)
            if ros:
                out.append(f'{ros.group(1)}: {ros.group(2)}')
            elif _PYTHON_ERROR.match(line) and not line.startswith(('[INFO]', '[WARN]', '[DEBUG]')):
                out.append(line)
        if len(out) > limit:
            out = out[:limit] + [f'... and {len(out) - limit} more error lines in {self.log_path}']
        return out

    def cpu_seconds(self) -> float:
        """User + system CPU time [s] used so far (0 once the process has gone)."""
        try:
            fields = Path(f'/proc/{self.proc.pid}/stat').read_text().rsplit(')', 1)[1].split()
        except OSError:
            return 0.0
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')

    def interrupt(self) -> None:
        if self.alive():
            self.proc.send_signal(signal.SIGINT)

    def wait_or_kill(self, deadline: float) -> None:
        try:
            self.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


def stop_children_hurried_by(signals: StopSignals, children: list[Child], last: Iterable[str] = ()) -> bool:
    """:func:`stop_children`, hurried (no grace, 2 s for ``last``) by a SIGINT or SIGTERM meanwhile: a
    second Ctrl-C. Returns whether it was hurried (SIGKILLed children may need cleaning up after)."""
    last = list(last)
    signals.raise_at_once = True  # nothing of rclpy runs while the children are ended
    try:
        stop_children(children, last=last)
        return False
    except KeyboardInterrupt:
        signals.raise_at_once = False  # a third signal waits
        stop_children(children, last=last, grace=0.0, last_grace=2.0)
        return True
    finally:
        signals.raise_at_once = False


def stop_children(children: list[Child], last: Iterable[str] = (), grace: float = 5.0,
                  last_grace: float = 10.0) -> None:
    """SIGINT to every child, those named in ``last`` after the others (e.g. the recorder, so that it
    records to the end); SIGKILL for any still alive after its grace period [s]."""
    last = set(last)
    first_group = [c for c in children if c.name not in last]
    second_group = [c for c in children if c.name in last]
    for group, seconds in ((first_group, grace), (second_group, last_grace)):
        for child in group:
            child.interrupt()
        deadline = time.monotonic() + seconds
        for child in group:
            child.wait_or_kill(deadline)
