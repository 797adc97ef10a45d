"""Several "hosts" on one machine: network namespaces on a bridge of their own, with loss, delay and cuts.

A :class:`Lab` creates one namespace per host and one switch namespace with a bridge; each host's
``lan0`` is a veth whose peer is a port of that bridge, with an address of 198.18.0.0/24 (the
benchmarking range, RFC 2544). Nothing is attached to the machine's own interfaces, routes or
iptables tables: every rule lives in the lab's namespaces, which are named ``iocs<pid>-<host>`` (so
leftovers of a crashed test say whose they are) and removed when the lab closes, also on failure.

Faults, inside the host namespaces only (this kernel has no netem):

- loss: ``iptables-legacy -A INPUT -i lan0 -p udp -m statistic --mode random --probability P -j DROP``
  on every host, so each packet between two hosts is dropped once with probability P. (A DROP in
  OUTPUT would make the sender's ``sendto`` fail with EPERM, which no real network does.)
- delay: ``-A OUTPUT -o lan0 -p udp -j NFQUEUE`` and :mod:`nfqueue_delay` in the namespace, so each
  packet between two hosts is delayed once by D (± jitter).
- partition: DROP of everything in and out of one host's ``lan0`` until healed.

Traffic between processes of one host (over its loopback) is never impaired.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from rtps_sniffer import RtpsSniffer

HERE = Path(__file__).resolve().parent
IPTABLES = 'iptables-legacy'
LAN = 'lan0'
SUBNET = '198.18.0'
_CLONE_NEWNET = 0x40000000


def unavailable() -> str:
    """Why a lab cannot be built here ('' when it can): root, ip netns, iptables-legacy, NFQUEUE."""
    if os.geteuid() != 0:
        return 'network namespaces need root'
    for tool in ('ip', IPTABLES):
        if shutil.which(tool) is None:
            return f'{tool} is not installed (Debian package {"iproute2" if tool == "ip" else "iptables"})'
    probe = f'iocs{os.getpid()}-probe'
    try:
        _run(['ip', 'netns', 'add', probe])
    except RuntimeError as exc:
        return f'cannot create a network namespace: {exc}'
    try:
        _run(['ip', 'netns', 'exec', probe, IPTABLES, '-A', 'OUTPUT', '-o', 'lo', '-p', 'udp', '-m', 'statistic',
              '--mode', 'random', '--probability', '0.5', '-j', 'NFQUEUE', '--queue-num', '0'])
        proc = subprocess.run(['ip', 'netns', 'exec', probe, sys.executable, '-c',
                               'import nfqueue_delay; nfqueue_delay.Delayer(0, 0.0)'], cwd=HERE,
                              capture_output=True, text=True, timeout=60)
        if proc.returncode != 0:
            return f'NFQUEUE is not usable: {proc.stderr.strip().splitlines()[-1:]}'
    except RuntimeError as exc:
        return f'iptables in a namespace failed (statistic match or NFQUEUE missing?): {exc}'
    finally:
        subprocess.run(['ip', 'netns', 'del', probe], capture_output=True)
    return ''


def _run(argv: Sequence[str]) -> str:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=60)
    if proc.returncode != 0:
        raise RuntimeError(f'{" ".join(argv)}: {proc.stderr.strip()}')
    return proc.stdout


@dataclass(frozen=True)
class Host:
    """One "machine" of the lab."""

    name: str
    netns: str
    address: str

    def argv(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside this host's namespace."""
        return ['ip', 'netns', 'exec', self.netns, *argv]


@contextlib.contextmanager
def in_netns(netns: str) -> Iterator[None]:
    """Run the block's system calls (e.g. creating a socket) in namespace ``netns``, in this thread only."""
    libc = ctypes.CDLL('libc.so.6', use_errno=True)
    own = os.open('/proc/thread-self/ns/net', os.O_RDONLY)
    target = os.open(f'/run/netns/{netns}', os.O_RDONLY)
    try:
        if libc.setns(target, _CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f'setns {netns}')
        try:
            yield
        finally:
            libc.setns(own, _CLONE_NEWNET)
    finally:
        os.close(own)
        os.close(target)


def netns_sniffer(interface: str, netns: str) -> RtpsSniffer:
    """An :class:`~rtps_sniffer.RtpsSniffer` on ``interface`` of namespace ``netns``."""
    with in_netns(netns):
        return RtpsSniffer(interface)


class Lab:
    """Hosts in network namespaces on one bridge; use as a context manager (everything is removed on exit)."""

    def __init__(self, hosts: Sequence[str], tag: str | None = None) -> None:
        self.tag = tag or f'iocs{os.getpid()}'
        self.switch = f'{self.tag}-switch'
        self.hosts = {name: Host(name, f'{self.tag}-{name}', f'{SUBNET}.{k + 1}') for k, name in enumerate(hosts)}
        self._delayers: dict[str, subprocess.Popen] = {}
        self._rules: dict[str, list[list[str]]] = {}
        self._created: list[str] = []

    def __enter__(self) -> Lab:
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _add_netns(self, name: str) -> None:
        _run(['ip', 'netns', 'add', name])
        self._created.append(name)
        _run(['ip', '-n', name, 'link', 'set', 'lo', 'up'])

    def _build(self) -> None:
        self._add_netns(self.switch)
        _run(['ip', '-n', self.switch, 'link', 'add', 'br0', 'type', 'bridge'])
        _run(['ip', '-n', self.switch, 'link', 'set', 'br0', 'up'])
        for k, host in enumerate(self.hosts.values()):
            self._add_netns(host.netns)
            port = f'port{k}'
            _run(['ip', 'link', 'add', LAN, 'netns', host.netns, 'type', 'veth', 'peer', 'name', port,
                  'netns', self.switch])
            _run(['ip', '-n', self.switch, 'link', 'set', port, 'master', 'br0', 'up'])
            _run(['ip', '-n', host.netns, 'addr', 'add', f'{host.address}/24', 'dev', LAN])
            _run(['ip', '-n', host.netns, 'link', 'set', LAN, 'up'])

    def close(self) -> None:
        for proc in self._delayers.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self._delayers.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._delayers.clear()
        for name in reversed(self._created):
            subprocess.run(['ip', 'netns', 'del', name], capture_output=True)
        self._created.clear()

    def ports(self) -> list[str]:
        """The bridge's ports (in the switch namespace), one per host."""
        return [f'port{k}' for k in range(len(self.hosts))]

    # -- faults ------------------------------------------------------------------------------

    def _iptables(self, host: Host, rule: list[str]) -> None:
        _run(host.argv([IPTABLES, *rule]))

    def impair(self, loss: float = 0.0, delay: float = 0.0, jitter: float = 0.0,
               hosts: Sequence[str] | None = None, seed: int = 0) -> None:
        """Every packet between two hosts is lost with probability ``loss`` and delayed ``delay`` ± ``jitter`` s."""
        for k, name in enumerate(hosts or list(self.hosts)):
            host = self.hosts[name]
            if loss > 0:
                self._iptables(host, ['-A', 'INPUT', '-i', LAN, '-p', 'udp', '-m', 'statistic', '--mode', 'random',
                                      '--probability', f'{loss:.4f}', '-j', 'DROP'])
            if delay > 0:
                proc = subprocess.Popen(host.argv([sys.executable, str(HERE / 'nfqueue_delay.py'), '--queue', '0',
                                                   '--delay', str(delay), '--jitter', str(jitter),
                                                   '--seed', str(seed + k)]),
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                self._delayers[name] = proc
                line = proc.stdout.readline() if proc.stdout else ''
                if line.strip() != 'ready':
                    raise RuntimeError(f'the delayer of {name} did not start: {line}')
                self._iptables(host, ['-A', 'OUTPUT', '-o', LAN, '-p', 'udp', '-j', 'NFQUEUE', '--queue-num', '0'])

    def partition(self, name: str) -> None:
        """Cut host ``name`` off the bridge (both directions) until :meth:`heal`."""
        host = self.hosts[name]
        self._iptables(host, ['-I', 'INPUT', '1', '-i', LAN, '-j', 'DROP'])
        self._iptables(host, ['-I', 'OUTPUT', '1', '-o', LAN, '-j', 'DROP'])

    def heal(self, name: str) -> None:
        host = self.hosts[name]
        self._iptables(host, ['-D', 'INPUT', '-i', LAN, '-j', 'DROP'])
        self._iptables(host, ['-D', 'OUTPUT', '-o', LAN, '-j', 'DROP'])

    def counters(self, name: str) -> str:
        """The host's iptables rules with packet counts (for a report)."""
        return _run(self.hosts[name].argv([IPTABLES, '-L', '-v', '-n', '-x']))


def domain_ports(domain_id: int) -> range:
    """Every UDP port of a DDS domain (RTPS: 7400 + 250 d, 250 ports)."""
    base = 7400 + 250 * domain_id
    return range(base, base + 250)


def wait_for_line(stream, predicate, what: str, limit: float = 600.0) -> str:
    """Read ``stream`` until a line satisfies ``predicate``; a hang guard of ``limit`` s, not a timing bound."""
    end = time.monotonic() + limit
    for line in stream:
        if predicate(line):
            return line
        if time.monotonic() > end:
            break
    raise AssertionError(f'never saw {what}')


def iocs_argv(*args: str) -> list[str]:
    """``python -m iocs_bringup.cli ARGS`` (the ``iocs`` command of this venv)."""
    return [sys.executable, '-m', 'iocs_bringup.cli', *args]


@dataclass
class MultiHostRun:
    """One ``iocs run`` on the lab's first host with remote agents on the others (``iocs host --once``)."""

    lab: Lab
    scenario: str
    placement: dict[str, tuple[int, ...]]  # host -> the agents it runs (the first host: the run)
    domain_id: int
    output: Path
    overrides: tuple[str, ...] = ('run.mode=free',)
    extra: tuple[str, ...] = ()  # more `iocs run` arguments (e.g. --restart)
    host_extra: tuple[str, ...] = ()  # more `iocs host` arguments (e.g. --agent-param stale_after=0.5)

    def __post_init__(self) -> None:
        self.hosts: list[subprocess.Popen] = []
        self.run: subprocess.Popen | None = None
        self.stderr_seen = ''

    def wait_for_tick(self, tick: int, limit: float = 600.0) -> int:
        """Read the run's progress lines until it reports ``tick`` or later; returns the tick seen."""
        assert self.run is not None and self.run.stderr is not None
        end = time.monotonic() + limit
        for line in self.run.stderr:
            self.stderr_seen += line
            if ': tick ' in line:
                seen = int(line.split(': tick ')[1].split()[0])
                if seen >= tick:
                    return seen
            if time.monotonic() > end:
                break
        raise AssertionError(f'the run never reached tick {tick}:\n{self.stderr_seen[-3000:]}')

    def start(self) -> subprocess.Popen:
        main, *others = list(self.placement)
        remote = []
        for name in others:
            agents = ','.join(map(str, self.placement[name]))
            remote += ['--remote-agents', f'{name}:{agents}']
            host = self.lab.hosts[name]
            self.hosts.append(subprocess.Popen(
                host.argv(iocs_argv('host', '--agents', agents, '--domain-id', str(self.domain_id),
                                    '--interface', LAN, '--name', name, '--once', '--output', str(self.output),
                                    *self.host_extra)),
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True))
        sets = [a for o in self.overrides for a in ('--set', o)]
        self.run = subprocess.Popen(
            self.lab.hosts[main].argv(iocs_argv('run', self.scenario, *sets, '--domain-id', str(self.domain_id),
                                                '--interface', LAN, *remote, '--output', str(self.output),
                                                '--no-record', '--json', *self.extra)),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        return self.run

    def finish(self, limit: float = 900.0) -> dict:
        """Wait for the run's JSON summary (a hang guard of ``limit`` s) and for the hosts to exit."""
        import json

        assert self.run is not None
        out, err = self.run.communicate(timeout=limit)
        self.stderr_tail = (self.stderr_seen + (err or ''))[-3000:]
        for proc in self.hosts:
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                pass
        try:
            return json.loads(out)
        except ValueError:
            raise AssertionError(f'no summary from iocs run (exit {self.run.returncode}):\n'
                                 f'{self.stderr_tail}') from None

    def close(self) -> None:
        for proc in [*([self.run] if self.run else []), *self.hosts]:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc in [*([self.run] if self.run else []), *self.hosts]:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
