"""Run a scenario end to end: load it, put its rig together, start it, wait for it, watch it.

What stands in for camera and robots is the rig's backend (:mod:`iocs_bringup.rig`): the simulator
publishing ideal poses (default), the simulator seen through a rendered camera and the vision node,
emulated e-pucks, or real e-pucks seen by the vision node. The orchestrator knows no backend: it
starts the processes the rig lists, waits for the rig's nodes, and watches the truth topics the rig
names.

Use it from the command line (``iocs run``) or from Python::

    from iocs_bringup.orchestrator import run
    result = run('config/scenarios/paper_static.yaml', overrides=['run.mode=free'])
    print(result.converged, result.converged_tick, result.bag_path)

Every child gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (unless told otherwise) and a
``ROS_DOMAIN_ID`` that nothing else on the machine uses. The run stops on convergence, after
``run.max_ticks``, when nothing moves any more (a stall: no tick in lock-step, no pose in
free-running), on ``run.wall_timeout``, when a child dies or an unexpected node publishes on one of
the run's topics, or on Ctrl-C/SIGINT/SIGTERM; on every path every child is ended (SIGINT, then
SIGKILL after a grace period) and the bag is closed last.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import rclpy
import yaml
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from iocs_agent import names
from iocs_agent.graph import PublisherWatch
from iocs_agent.runtime import tick_of_stamp
from iocs_agent.scenario import Scenario, load_scenario, write_resolved
from iocs_agent.spin import LEAN_EXECUTOR, StopSignals, executor_kind, make_executor
from iocs_agent.units import m_to_px
from iocs_bringup.discovery import LOOPBACK, SUPER_CLIENT_ROLES, DiscoveryError, DiscoveryServer, start_server
from iocs_bringup.monitor import MonitorNode
from iocs_bringup.processes import (
    Child,
    Discovery,
    DomainError,
    claim_domain,
    interface_address,
    node_argv,
    participant_environment,
    scoped_environment,
    stop_children_hurried_by,
)
from iocs_bringup.rig import (
    Backend,
    ProcessSpec,
    Rig,
    RigError,
    RigOptions,
    backend_for,
    config_dir,
    is_server_address,
    ros_parameters,
)
from iocs_bringup.rig import rig_for as build_rig
from iocs_bringup.tracker import REORDER_WINDOW, ConvergenceTracker

EXIT_CONVERGED = 0
EXIT_NOT_CONVERGED = 1
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
DRAIN_SECONDS = 0.5  # s between the end of a run and stopping its processes, for the recorder
# A run whose robots stay stalled (iocs_sim.liveness: 5 s without progress or motion) this much longer
# ends as a deadlock; a shorter stall is only reported (agents that stopped on stale inputs recover).
DEADLOCK_GRACE_SECONDS = 10.0
STALL_SECONDS = 5.0  # s without a tick (lock-step) or a pose (free-running) before a run is declared stalled
START_ATTEMPTS = 5  # calls of /iocs/start before giving up (a lossy network may lose one)
START_ATTEMPT_SECONDS = 3.0
ORCHESTRATOR_CPU = 'orchestrator'  # RunResult.cpu_seconds' key of this process (with the monitor node)
MAX_RESTARTS = 5  # restarts of one process in a run (run(restart=True)) before its death ends the run


def spin_some(executor: Any, monitor: MonitorNode, timeout: float, budget: float = 0.25,
              stop: Callable[[], bool] = lambda: False) -> None:
    """Wait up to ``timeout`` s for a callback, then run the monitor's callbacks already waiting, for up
    to ``budget`` s. (``spin_once`` runs one: a loop that does more between two calls, such as the graph
    checks, fell seconds behind the poses at start-up on a loaded machine, and the run was taken for stalled.)

    Every call passes the same ``timeout``: rclpy's ``SingleThreadedExecutor`` (``IOCS_EXECUTOR=single``;
    the events executor serves its queue in order of arrival) keeps the ready entities of one wait
    only while the arguments stay the same, else it waits again and serves the first ready
    subscription (agent 0's) first; alternating timeouts starved the other agents' poses (at N = 64
    the monitor had agent 0's up to tick 1266 and the others' up to about 490). ``stop()`` ends it
    early (a signal)."""
    end = time.monotonic() + budget
    executor.spin_once(timeout_sec=timeout)
    while time.monotonic() < end and not stop():
        before = monitor.handled
        executor.spin_once(timeout_sec=timeout)
        if monitor.handled == before:
            return


class RunError(RuntimeError):
    """The run could not be started, or a process failed."""


@dataclass
class RunResult:
    """What a run gives back, also written as ``summary.json`` in the run directory.

    ``reason``: ``converged``, ``max_ticks``, ``wall_timeout``, ``interrupted``, ``deadlock`` (the robots
    stopped short of the formation: no progress and no motion for ``LivenessParams.window`` plus
    ``DEADLOCK_GRACE_SECONDS``, e.g. two
    robots that the safety stage holds facing each other), ``stalled: ...`` (no more poses or ticks
    arrive) or ``error: ...`` (a process failed, or an intruder published). ``stalls``: every tick at
    which the robots were found stalled (from tick 0); ``deadlocked``: still stalled at the end.
    ``converged_tick`` counts from the start of the last goal phase; the snapshots' ``tick`` from tick 0.
    """

    scenario: str
    mode: str
    reason: str
    converged: bool
    converged_tick: int | None
    ticks: int
    wall_time: float
    run_dir: str
    bag_path: str | None
    domain_id: int
    backend: str = 'sim'
    phase_ticks: dict[int, int] = field(default_factory=dict)
    max_excursion_m: float = 0.0
    at_convergence: dict[str, Any] | None = None
    final: dict[str, Any] | None = None
    metres_per_pixel: float = 1.0
    run_time: float = 0.0  # s from the start of tick 0 to the end
    # user + system CPU [s] of each child, and of this process since the run began as 'orchestrator' (its
    # monitor reads every pose)
    cpu_seconds: dict[str, float] = field(default_factory=dict)
    startup_cpu_seconds: dict[str, float] = field(default_factory=dict)  # the same, until tick 0 was started
    events: list[str] = field(default_factory=list)  # what happened on the way (dead-man stops, warnings)
    stalls: list[int] = field(default_factory=list)
    deadlocked: bool = False

    @property
    def exit_code(self) -> int:
        if self.reason == 'interrupted':
            return EXIT_INTERRUPTED
        if self.reason.startswith('error'):
            return EXIT_ERROR
        return EXIT_CONVERGED if self.converged else EXIT_NOT_CONVERGED


# ROS_DISCOVERY_SERVER of the first run's monitor in this process: Fast DDS reads it once per process, so
# a later run with another discovery (no server, or another server) would see no node at all.
_process_discovery: list[str | None] = []


def _check_process_discovery(server: str | None) -> None:
    if not _process_discovery:
        _process_discovery.append(server)
    elif _process_discovery[0] != server:
        def name(s: str | None) -> str:
            return f'the discovery server {s}' if s else 'simple discovery'
        raise RunError(f'this Python process already ran a run with {name(_process_discovery[0])}; Fast DDS keeps '
                       f'that for the process, so a run with {name(server)} must start in a new process '
                       '(e.g. `iocs run` from the shell)')


def _stderr_progress(stream: TextIO) -> Callable[[str], None]:
    tty = stream.isatty()

    def show(line: str) -> None:
        stream.write(('\r' + line.ljust(78)) if tty else line + '\n')
        stream.flush()
    return show


def run(
    scenario_path: str | Path,
    overrides: Sequence[str] = (),
    *,
    output_dir: str | Path = 'runs',
    domain_id: int | None = None,
    discovery_range: str = 'LOCALHOST',
    record: bool = True,
    seed: int | None = None,
    startup_timeout: float = 60.0,
    stop_on_convergence: bool = True,
    stall_timeout: float = STALL_SECONDS,
    view_port: int | None = None,
    hardware: str = 'sim',
    hardware_file: str | Path | None = None,
    camera: bool = False,
    camera_file: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    remote_agents: Mapping[int, str] | Sequence[int] = (),
    remote_timeout: float | None = None,
    interface: str = '',
    udp_only: bool = False,
    restart: bool = False,
    pack: int = 1,
    discovery: str = 'auto',
) -> RunResult:
    """Run a scenario end to end and return its result.

    Args:
        scenario_path: the scenario YAML.
        overrides: ``section.key=value`` changes to the scenario (e.g. ``control.iocs=false``).
        output_dir: where the run directory (scenario, params, logs, bag, summary) is created.
        domain_id: ROS_DOMAIN_ID of the run; default: a domain nobody on this machine uses. A
            domain another iocs run holds is refused.
        discovery_range: ROS_AUTOMATIC_DISCOVERY_RANGE; keep LOCALHOST on shared machines.
        record: write a bag.
        seed: initial-pose seed, overriding the scenario's.
        startup_timeout: seconds to wait for every node to come up.
        stop_on_convergence: stop at convergence (else run to ``run.max_ticks``, e.g. to benchmark).
        stall_timeout: seconds without a tick (lock-step) or without a robot's pose (free-running)
            after which the run ends as stalled.
        view_port: also start the live view (markers and a web page on http://127.0.0.1:PORT/).
        hardware: what stands in for the robots: ``sim`` (the kinematic simulator), ``emulated``
            (e-puck emulators on ptys, one bridge process per robot) or ``epuck`` (real robots from
            ``hardware_file``, poses from the vision node); see :data:`iocs_bringup.rig.BACKENDS`.
        hardware_file: the robots of ``epuck`` (default config/hardware/epuck.yaml).
        camera: with ``sim``: close the loop through a rendered camera and the vision node
            (sim -> frames -> vision -> agents), free-running, with colliding robot bodies; the true
            poses are recorded on ``/sim/truth/agent_<i>/pose`` and convergence is judged on them.
        camera_file: camera settings (iocs_vision.config); default config/camera/rendered.yaml
            (sim) or config/camera/webcam.yaml (epuck); ``'external'`` with ``epuck``: start no
            vision node and wait for someone else's poses on ``/agent_<i>/pose``.
        progress: called with a one-line status about once a second; default: stderr.
        remote_agents: agents that other machines run (``iocs host --agents ...``), as ids or as
            ``{agent: host name}`` (named in the error when they do not show up); they are waited for
            (``remote_timeout`` s, default ``startup_timeout``) and judged like the others.
        interface: discovery and data on this network interface only (implies range SUBNET there).
        udp_only: no shared memory between this machine's processes: every message is a UDP packet.
        restart: an agent process that dies is started again (free-running only), up to
            :data:`MAX_RESTARTS` times; each restart is an entry of ``RunResult.events``.
        pack: agents per agent process (``iocs_agent.pack``); 1: one process per agent. Remote agents
            are not packed here.
        discovery: how the run's participants find each other: ``auto`` (a discovery server of the run
            when LOCALHOST discovery would have more participants than it matches), ``simple`` (never;
            such a run is refused), ``server`` (always; on ``interface`` if one is given, else on the
            loopback), or ``ADDRESS:PORT`` of a discovery server someone else runs; see
            :mod:`iocs_bringup.discovery` and docs/network.md.

    Raises:
        ScenarioError: the scenario is invalid (nothing was started).
        ValueError: a backend, camera file, hardware file or domain that cannot be used.
    """
    backend = backend_for(hardware, camera)
    # The seed as a scenario value: validated like one, and recorded in the run's scenario.yaml.
    seeded = [] if seed is None else [f'initial.seed={seed}']
    scenario = load_scenario(scenario_path, [*overrides, *seeded, *backend.scenario_overrides])
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    run_dir = Path(output_dir) / f'{scenario.name}-{stamp}-{os.getpid()}'
    remote = dict(remote_agents) if isinstance(remote_agents, Mapping) else {int(a): '' for a in remote_agents}
    if restart and scenario.run.mode != 'free':
        raise ValueError('restarting agents needs a free-running run (run.mode=free): a lock-step agent cannot '
                         'rejoin in the middle of the ticks')
    transport = Discovery(discovery_range, interface, discovery if is_server_address(discovery) else '', udp_only)
    options = RigOptions(run_dir, record, seed, view_port, _camera_settings(backend, camera_file),
                         _hardware(backend, hardware_file, scenario.num_agents), tuple(sorted(remote)), pack=pack,
                         discovery=discovery, discovery_range=transport.effective_range)
    rig = build_rig(scenario, backend, options)
    if rig.discovery == 'server' and remote and not interface:
        raise ValueError("other machines cannot reach a discovery server of the run on 127.0.0.1: give --interface "
                         'IF (the server then listens there) or --discovery ADDRESS:PORT')
    try:
        claim = claim_domain(domain_id)
    except DomainError as exc:
        raise ValueError(str(exc)) from None
    with claim:
        (run_dir / 'logs').mkdir(parents=True)
        scenario_file = write_resolved(scenario, run_dir / 'scenario.yaml').resolve()
        bag_path = run_dir / 'bag' if record else None
        params_file = run_dir / 'params.yaml'
        params_file.write_text(yaml.safe_dump(ros_parameters(rig, scenario_file, bag_path.resolve() if bag_path
                                                             else None), sort_keys=False))
        execution = _Execution(rig, scenario, run_dir, params_file, claim.domain_id, discovery_range,
                               progress or _stderr_progress(sys.stderr), stall_timeout, discovery=transport,
                               remote_hosts=remote, restart=restart,
                               remote_timeout=startup_timeout if remote_timeout is None else remote_timeout)
        if claim.had_participants:
            execution.event(f'ROS_DOMAIN_ID {claim.domain_id} already had DDS participants: every publisher on the '
                            "run's topics that is not part of the run ends it")
        result = execution.execute(startup_timeout, stop_on_convergence)
    result.bag_path = str(bag_path) if bag_path else None
    (run_dir / 'summary.json').write_text(json.dumps(asdict(result), indent=2))
    return result


def _camera_settings(backend: Backend, camera_file: str | Path | None) -> Any:
    """The vision node's camera of this run, or None when no vision node is started."""
    if not backend.camera_file or str(camera_file) == 'external':
        if str(camera_file) == 'external' and backend.name != 'epuck':
            raise RigError("camera_file 'external' is for --hardware epuck (your own camera node)")
        return None
    from iocs_vision.config import CameraConfigError, load_camera_config

    path = Path(camera_file) if camera_file else config_dir() / 'camera' / backend.camera_file
    settings = load_camera_config(path)
    if backend.name.endswith('+camera') and settings.source != 'topic':
        raise CameraConfigError(f'{path}: source: the rendered camera needs source: topic, got {settings.source!r}')
    return settings


def _hardware(backend: Backend, hardware_file: str | Path | None, num_agents: int) -> Any:
    if backend.name != 'epuck':
        if hardware_file is not None:
            raise RigError(f'a hardware file is for --hardware epuck, not {backend.name}')
        return None
    from epuck_bridge.config import load_hardware

    return load_hardware(hardware_file or config_dir() / 'hardware' / 'epuck.yaml', num_agents)


class _Execution:
    """One run of a rig: its children, the monitor and what happened."""

    def __init__(self, rig: Rig, scenario: Scenario, run_dir: Path, params_file: Path, domain: int,
                 discovery_range: str, show: Callable[[str], None], stall_timeout: float,
                 discovery: Discovery | None = None, remote_hosts: Mapping[int, str] | None = None,
                 restart: bool = False, remote_timeout: float = 60.0) -> None:
        self.rig = rig
        self.scenario = scenario
        self.run_dir = run_dir
        self.params_file = params_file
        self.domain = domain
        self.discovery_range = discovery_range
        self.show = show
        self.stall_timeout = stall_timeout
        self.discovery = discovery or Discovery(discovery_range)
        self.env = self.discovery.environment(domain, run_dir)
        self.remote_hosts = dict(remote_hosts or {})
        self.remote_timeout = remote_timeout
        self.restart = restart
        self.restarts: dict[str, int] = {}
        self._remote_gone: dict[str, float] = {}  # remote node -> time.monotonic() it left the graph
        self.children: list[tuple[ProcessSpec, Child]] = []
        self.last_child_error = ''  # the newest error line of a child's log, as forwarded to the console
        self.events: list[str] = []
        self.tracker = ConvergenceTracker(scenario.formation, scenario.control, scenario.run.convergence_box,
                                          scenario.run.max_ticks, scenario.arena)
        self._stopped_devices: set[str] = set()
        self.discovery_server: DiscoveryServer | None = None
        self.startup_cpu: dict[str, float] = {}
        # SIGINT and SIGTERM end the run like Ctrl-C, as KeyboardInterrupt at the next safe point (after
        # an executor wait, in _check_children, before each spawn).
        # (An explicit SIGINT handler, too: a process started as a background job of a script inherits
        # SIGINT as ignored, and Python's KeyboardInterrupt then never fires.)
        self.signals = StopSignals()

    def event(self, text: str) -> None:
        self.events.append(text)
        self.show(f'{self.scenario.name}: {text}')

    # -- the run -----------------------------------------------------------------------------

    def execute(self, startup_timeout: float, stop_on_convergence: bool) -> RunResult:
        sc = self.scenario
        context = rclpy.Context()
        monitor: MonitorNode | None = None
        executor: Any = None
        started, own_cpu = time.monotonic(), time.process_time()
        reason = 'error: not started'
        ticking = None
        self.signals.__enter__()
        try:
            self._start_discovery_server()
            self.signals.check()
            # This process joins the run's graph too (the monitor): same domain and discovery. Fast DDS
            # reads ROS_DISCOVERY_SERVER when the context's participant is made, with its first node.
            monitor_env = self._monitor_environment()
            _check_process_discovery(monitor_env.get('ROS_DISCOVERY_SERVER'))
            with scoped_environment(monitor_env):
                rclpy.init(context=context, domain_id=self.domain, signal_handler_options=SignalHandlerOptions.NO)
                monitor = MonitorNode(self.tracker, sc.run.mode, self.rig.truth_topics, self.rig.truth_array,
                                      context=context)
            self._publishers = PublisherWatch(monitor)
            # The lean executor: the monitor takes a message per pose (per tick with the simulator's /sim/poses; at
            # N = 64, free-running, one per pose cost this process 0.29 core on rclpy's single-threaded executor,
            # 0.17 on the events executor).
            executor = make_executor(executor_kind(default=LEAN_EXECUTOR), context=context)
            executor.add_node(monitor)
            self._start_children(startup_timeout)
            self.show(f'{sc.name}: started {len(self.children)} processes ({self.rig.backend}, '
                      f'ROS_DOMAIN_ID={self.domain}), waiting for the graph')
            if self.rig.by_role('view'):
                port = self.rig.by_role('view')[0].parameters['port']
                self.show(f'{sc.name}: live view on http://127.0.0.1:{port}/')
            if self.rig.backend == 'epuck' and not self.rig.camera:
                self.show(f'{sc.name}: waiting for an external camera: poses on /agent_<i>/pose')
            self._wait_for_graph(monitor, executor, startup_timeout)
            self._call_start(monitor, executor)
            ticking = time.monotonic()
            self.startup_cpu = {**{child.name: child.cpu_seconds() for _, child in self.children},
                                ORCHESTRATOR_CPU: time.process_time() - own_cpu}
            reason = self._watch(monitor, executor, stop_on_convergence)
        except KeyboardInterrupt:
            reason = 'interrupted'
        except (RunError, DiscoveryError) as exc:
            # A wait cut short by Ctrl-C (e.g. for the discovery server) may end in an error: interrupted.
            reason = 'interrupted' if self.signals() else f'error: {exc}'
        finally:
            run_time = time.monotonic() - ticking if ticking is not None else 0.0
            cpu = {**{child.name: child.cpu_seconds() for _, child in self.children},
                   ORCHESTRATOR_CPU: time.process_time() - own_cpu}
            if self.rig.by_role('recorder') and reason in ('converged', 'max_ticks'):
                # The recorder may be a few messages behind; they are lost once their publishers exit.
                # (In lock-step the sim holds at its last tick meanwhile.)
                time.sleep(DRAIN_SECONDS)
            if stop_children_hurried_by(self.signals, [c for _, c in self.children],
                                        last=[s.name for s in self.rig.by_role('recorder')]):
                self._stop_killed_bridges()
            self._forward_child_errors()
            try:
                if executor is not None:
                    executor.shutdown()
            finally:
                if monitor is not None:
                    monitor.destroy_node()
                rclpy.try_shutdown(context=context)
                if self.discovery_server is not None:
                    self.discovery_server.stop()
                self.signals.__exit__()
        t = self.tracker
        return RunResult(
            scenario=sc.name, mode=sc.run.mode, reason=reason,
            converged=t.converged_tick is not None and not reason.startswith(('error', 'stalled')),
            converged_tick=t.converged_tick, ticks=t.last.tick if t.last else 0,
            wall_time=time.monotonic() - started, run_dir=str(self.run_dir), bag_path=None, domain_id=self.domain,
            backend=self.rig.backend, phase_ticks=dict(t.phase_ticks), max_excursion_m=t.max_excursion,
            at_convergence=t.converged.as_dict() if t.converged else None,
            final=t.last.as_dict() if t.last else None, metres_per_pixel=sc.metres_per_pixel,
            run_time=run_time, cpu_seconds=cpu, startup_cpu_seconds=dict(self.startup_cpu), events=list(self.events),
            stalls=list(t.stalls), deadlocked=t.deadlocked)

    def _start_children(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for spec in self.rig.processes:
            while not all(path.exists() for path in spec.start_after):
                self._check_children()
                if time.monotonic() > deadline:
                    missing = [str(p) for p in spec.start_after if not p.exists()]
                    raise RunError(f'{spec.name} waits for {", ".join(missing)}, which did not appear')
                time.sleep(0.02)
            self.signals.check()
            self.children.append((spec, self._spawn(spec, f'{spec.name}.log')))

    def _spawn(self, spec: ProcessSpec, log_name: str) -> Child:
        # A process of several nodes gets no __ns remapping: each of its nodes has its own namespace.
        namespace = '/' if spec.more_nodes else spec.namespace
        return Child(spec.name, node_argv(spec.module, self.params_file, namespace, spec.args), self._child_env(spec),
                     self.run_dir / 'logs' / log_name)

    def _monitor_environment(self) -> dict[str, str]:
        """What this process's own participant (the monitor) needs of the run's environment."""
        env = participant_environment(self.env)
        if self.discovery.server:
            env['ROS_SUPER_CLIENT'] = 'TRUE'  # the monitor checks every topic's endpoints, not only its own
        return env

    def _start_discovery_server(self) -> None:
        """Start the run's discovery server if the rig asks for one (on the run's interface, else the loopback)
        and make every participant of the run a client of it."""
        if self.rig.discovery != 'server':
            return
        address = interface_address(self.discovery.interface) if self.discovery.interface else LOOPBACK
        self.discovery_server = start_server(self.domain, self.run_dir, address)
        self.discovery = replace(self.discovery, server=f'{address}:{self.discovery_server.port}')
        self.env = self.discovery.environment(self.domain, self.run_dir)
        self.show(f'{self.scenario.name}: discovery server on {address}:{self.discovery_server.port} '
                  f'(pid {self.discovery_server.pid}) for {self.rig.participants} participants')

    def _child_env(self, spec: ProcessSpec) -> dict[str, str]:
        if self.discovery.server and spec.role in SUPER_CLIENT_ROLES:
            return {**self.env, 'ROS_SUPER_CLIENT': 'TRUE'}
        return self.env

    # -- waiting -----------------------------------------------------------------------------

    def _spin(self, executor: Any, monitor: MonitorNode, timeout: float, budget: float = 0.25) -> None:
        """:func:`spin_some`, then KeyboardInterrupt if a signal came meanwhile."""
        spin_some(executor, monitor, timeout, budget, stop=self.signals)
        self.signals.check()

    def _wait_for_graph(self, monitor: MonitorNode, executor: Any, timeout: float) -> None:
        """Until every node of the rig is up, the recorder has subscribed to every recorded topic and
        every pose topic has a publisher."""
        expected = self.rig.expected_nodes()
        recorded = list(self.rig.record_topics)
        pose_topics = [names.pose_topic(i) for i in range(self.scenario.num_agents)]
        started = time.monotonic()
        deadline = started + timeout
        next_report = time.monotonic() + 10.0
        while True:
            self._spin(executor, monitor, 0.05)
            self._check_children()
            self._forward_child_errors()
            missing = expected - set(monitor.get_node_names_and_namespaces())
            unrecorded = [t for t in recorded if not any(
                i.node_name == names.RECORDER_NODE for i in monitor.get_subscriptions_info_by_topic(t))]
            no_source = [t for t in pose_topics if not monitor.get_publishers_info_by_topic(t)]
            if not missing and not unrecorded and not no_source:
                return
            what = (f'nodes {sorted(f"{ns.rstrip(chr(47))}/{n}" for n, ns in missing)}' if missing else '') + \
                (f' unrecorded topics {unrecorded[:3]}' if unrecorded else '') + \
                (f' no pose publisher on {no_source[:3]}' if no_source else '')
            remote_missing = self._missing_remote(missing)
            if remote_missing and len(remote_missing) == len(missing) and not unrecorded and not no_source:
                if time.monotonic() > started + self.remote_timeout:
                    raise RunError(self._remote_error(remote_missing))
            elif time.monotonic() > deadline:
                raise RunError(f'not up after {timeout:.0f} s: {what.strip()}')
            if time.monotonic() > next_report:
                self.show(f'{self.scenario.name}: still waiting for {what.strip()}')
                next_report = time.monotonic() + 10.0

    def _missing_remote(self, missing: set[tuple[str, str]]) -> list[ProcessSpec]:
        return [spec for spec in self.rig.remote if (spec.node, spec.namespace) in missing]

    def _remote_error(self, specs: list[ProcessSpec]) -> str:
        """Which remote agents did not show up, from which host, and the command that starts them there."""
        by_host: dict[str, list[int]] = {}
        for spec in specs:
            agent = int(spec.parameters['agent_id'])
            by_host.setdefault(self.remote_hosts.get(agent, ''), []).append(agent)
        parts = []
        for host, agents in sorted(by_host.items()):
            ids = ','.join(map(str, sorted(agents)))
            parts.append(f'agent(s) {ids} should come from {host or "another machine"}: is `iocs host --agents {ids} '
                         f'--domain-id {self.domain} {self._discovery_flags()}` running there, on the same network?')
        return f'remote agents did not appear in the graph after {self.remote_timeout:.0f} s: ' + '; '.join(parts)

    def _discovery_flags(self) -> str:
        """The discovery flags ``iocs host`` needs to find this run."""
        d = self.discovery
        flags = ['--interface IF' if d.interface else f'--discovery-range {d.effective_range}']
        if d.server:
            flags.append(f'--discovery {d.server}')
        return ' '.join(flags)

    def _watch_remote(self, monitor: MonitorNode) -> None:
        """An event when a remote agent leaves the graph (its host stopped, or a partition longer than the
        DDS lease) and when it comes back."""
        present = set(monitor.get_node_names_and_namespaces())
        now = time.monotonic()
        for spec in self.rig.remote:
            if (spec.node, spec.namespace) not in present:
                if spec.name not in self._remote_gone:
                    self._remote_gone[spec.name] = now
                    host = self.remote_hosts.get(int(spec.parameters['agent_id']), '') or 'its host'
                    self.event(f'remote {spec.name} left the graph (from {host})')
            elif spec.name in self._remote_gone:
                gone = now - self._remote_gone.pop(spec.name)
                self.event(f'remote {spec.name} is back after {gone:.1f} s')

    def _call_start(self, monitor: MonitorNode, executor: Any) -> None:
        """Ask the referee to start; retried, since one request or answer may be lost."""
        client = monitor.create_client(Trigger, names.START_SERVICE)
        for attempt in range(1, START_ATTEMPTS + 1):
            deadline = time.monotonic() + START_ATTEMPT_SECONDS
            while not client.service_is_ready() and time.monotonic() < deadline:
                self._spin(executor, monitor, 0.05)
                self._check_children()
            if client.service_is_ready():
                future = client.call_async(Trigger.Request())
                while not future.done() and time.monotonic() < deadline:
                    self._spin(executor, monitor, 0.05)
                    self._check_children()
                if future.done() and future.result() is not None:
                    if not future.result().success:
                        raise RunError(f'the referee refused to start: {future.result().message}')
                    return
                client.remove_pending_request(future)
            if attempt < START_ATTEMPTS:
                self.show(f'{self.scenario.name}: {names.START_SERVICE} did not answer; asking again '
                          f'({attempt + 1}/{START_ATTEMPTS})')
        raise RunError(f'{names.START_SERVICE} did not answer {START_ATTEMPTS} requests')

    # -- watching ----------------------------------------------------------------------------

    def _watch(self, monitor: MonitorNode, executor: Any, stop_on_convergence: bool) -> str:
        sc = self.scenario
        t0 = time.monotonic()
        next_report = t0 + 1.0
        next_check = t0 + 0.5
        last_tick, last_tick_time = -1, t0
        while True:
            self._spin(executor, monitor, 0.02)
            tracker = self.tracker
            if tracker.done and (stop_on_convergence or tracker.out_of_ticks):
                self._check_publishers()  # a stranger's poses must never make a run "converge"
                self.show(self._progress_line(time.monotonic() - t0, []))
                return 'converged' if stop_on_convergence and tracker.converged_tick is not None else 'max_ticks'
            if self._past_the_end(monitor):
                return 'max_ticks'
            if stop_on_convergence and self._deadlocked_for_good(tracker):
                window = tracker.liveness.window if tracker.liveness else 0.0
                self.show(f'{sc.name}: deadlock since tick {tracker.stalled_since}: no progress and no motion for '
                          f'{window + DEADLOCK_GRACE_SECONDS:.0f} s')
                return 'deadlock'
            self._check_children()
            now = time.monotonic()
            tick = tracker.last.tick if tracker.last else -1
            if tick != last_tick:
                last_tick, last_tick_time = tick, now
            if now >= next_check:
                next_check = now + 0.5
                self._check_publishers()
                self._forward_child_errors()
                if self.rig.remote:
                    self._watch_remote(monitor)
                stalled = self._stall(monitor, now, t0, last_tick, last_tick_time)
                if stalled:  # this loop may have been paused itself: judge again on what has arrived meanwhile
                    self._spin(executor, monitor, 0.0, budget=2.0)
                    tick = tracker.last.tick if tracker.last else -1
                    if tick != last_tick:
                        last_tick, last_tick_time = tick, time.monotonic()
                    stalled = self._stall(monitor, time.monotonic(), t0, last_tick, last_tick_time)
                if stalled:
                    self.show(f'{sc.name}: {stalled}')
                    return f'stalled: {stalled}'
            if now - t0 > sc.run.wall_timeout:
                return 'wall_timeout'
            if now >= next_report:
                self.show(self._progress_line(now - t0, monitor.silent_agents(now, since=t0)))
                next_report = now + 1.0

    def _deadlocked_for_good(self, tracker: ConvergenceTracker) -> bool:
        """Stalled, and still stalled ``DEADLOCK_GRACE_SECONDS`` of ticks later: robots that stopped
        themselves for a while (stale inputs, a network partition) move on before that."""
        if not tracker.deadlocked or tracker.stalled_since is None or tracker.last is None:
            return False
        return (tracker.last.tick - tracker.stalled_since) * self.scenario.control.dt >= DEADLOCK_GRACE_SECONDS

    def _past_the_end(self, monitor: MonitorNode) -> bool:
        """Free-running: the wall clock is past the last tick (and the late poses' window): even when the
        poses of the last ticks were lost on the way, the run is over."""
        if self.scenario.run.mode == 'lockstep' or monitor.goal_stamp_ns is None:
            return False
        tick = tick_of_stamp(monitor.get_clock().now().nanoseconds, monitor.goal_stamp_ns, self.scenario.control.dt)
        return tick > self.tracker.last_start + self.tracker.max_ticks + REORDER_WINDOW

    def _stall(self, monitor: MonitorNode, now: float, t0: float, last_tick: int, last_tick_time: float) -> str:
        """Why nothing moves any more ('' while the run is alive)."""
        limit = self.stall_timeout
        source = 'the camera (vision node)' if self.rig.camera else 'the pose source'
        heard = monitor.first_input_time
        silent = [] if heard is None else monitor.silent_agents(now, since=heard, after=limit)
        if silent and self.rig.camera:  # in lock-step too: lost robots stop, the ticks go on
            return (f'agent(s) {", ".join(map(str, silent))} had no pose for {limit:.0f} s: out of the camera\'s view '
                    'or their markers not found (see /vision/diagnostics)')
        if self.scenario.run.mode == 'lockstep':
            if now - last_tick_time <= limit:
                return ''
            where = f'the last error in logs/: {self.last_child_error}' if self.last_child_error else 'see logs/'
            return (f'no tick for {limit:.0f} s in lock-step (last complete tick {last_tick}): an agent or the '
                    f'simulator stopped answering ({where})')
        if heard is None:
            if now - t0 <= 3 * limit:  # a process that starts slowly on a loaded machine
                return ''
            return f'no pose of any robot for {now - t0:.0f} s since the start: is {source} working?'
        if silent:
            return f'no pose of agent(s) {", ".join(map(str, silent))} for {limit:.0f} s from {source}'
        if monitor.last_truth_time is None:
            if now - heard <= 3 * limit:  # the first true pose may take a while on a loaded machine
                return ''
            return f'no true pose for {now - heard:.0f} s since the first pose: is the ground truth published?'
        if now - monitor.last_truth_time > limit:
            return f'no true pose for {limit:.0f} s: the ground truth stopped arriving'
        # Judged on the poses' own ticks, not on this process's clock: a monitor seconds behind the poses
        # (a loaded machine at start-up) is not a stalled run.
        newest = max(monitor.newest_ticks.values(), default=-1)
        behind = (newest - last_tick) * self.scenario.control.dt
        # Every robot's poses still arrive (else it is silent, above): a tick is incomplete only when a
        # robot's pose of it is lost, so this takes long (a loaded machine lost bursts of poses here).
        if behind > 3 * limit:
            per_agent = ', '.join(f'{i}: {t}' for i, t in sorted(monitor.newest_ticks.items()))
            return (f'no complete tick for {behind:.0f} s of poses (last {last_tick}; newest tick per agent '
                    f'{per_agent or "none"}): the robots\' true poses no longer arrive together')
        return ''

    def _check_children(self) -> None:
        """Raise KeyboardInterrupt on a signal received, RunError on a dead child (unless it is restarted)."""
        self.signals.check()
        for k, (spec, child) in enumerate(self.children):
            if child.alive():
                continue
            code = child.proc.returncode
            if spec.role == 'bridge':
                self._dead_man(spec, code)
            if self.restart and spec.role == 'agent' and self.restarts.get(spec.name, 0) < MAX_RESTARTS:
                self._restart(k, spec, child, code)
                continue
            raise RunError(f'{child.name} exited with code {code}; its log ({child.log_path}) ends:\n{child.tail()}')

    def _restart(self, k: int, spec: ProcessSpec, child: Child, code: int) -> None:
        """Start a dead agent again; it rejoins from the pose it sees (a fresh controller)."""
        count = self.restarts[spec.name] = self.restarts.get(spec.name, 0) + 1
        child.log.close()
        tick = self.tracker.last.tick if self.tracker.last else 0
        self.children[k] = (spec, self._spawn(spec, f'{spec.name}.restart{count}.log'))
        self.event(f'{spec.name} exited with code {code} at tick {tick}; restarted ({count}/{MAX_RESTARTS}, '
                   f'log logs/{spec.name}.restart{count}.log)')

    def _stop_killed_bridges(self) -> None:
        """After a hurried teardown: stop the robots of bridges that were killed before they could."""
        for spec, child in self.children:
            if spec.role == 'bridge' and child.proc.returncode == -signal.SIGKILL:
                self._dead_man(spec, child.proc.returncode)

    def _dead_man(self, spec: ProcessSpec, code: int) -> None:
        """A bridge died: its robot keeps its last speed (the firmware has no watchdog), so stop it here."""
        if spec.device in self._stopped_devices:
            return
        self._stopped_devices.add(spec.device)
        from epuck_bridge.client import LinkError
        from epuck_bridge.deadman import stop_robot

        try:
            stop_robot(spec.device)
        except (LinkError, OSError) as exc:
            self.event(f'{spec.name} exited with code {code}; could NOT stop its robot on {spec.device}: {exc}')
        else:
            self.event(f'{spec.name} exited with code {code}; its robot on {spec.device} was stopped (dead man)')

    def _check_publishers(self) -> None:
        """Only the rig's nodes may publish on the run's topics: anything else ends the run."""
        for topic, allowed in self.rig.publishers.items():
            if not allowed:
                continue
            strangers = self._publishers.strangers(topic, allowed)
            if strangers:
                raise RunError(f'unexpected publisher {strangers[0]} on {topic}: only {", ".join(sorted(allowed))} '
                               'may publish there; the run was stopped')

    def _forward_child_errors(self) -> None:
        """Errors in the children's logs reach the console at once, not only logs/."""
        for _, child in self.children:
            for line in child.new_error_lines():
                self.show(f'{child.name}: {line}')
                self.last_child_error = f'{child.name}: {line}'

    def _progress_line(self, elapsed: float, silent: list[int]) -> str:
        """One status line; names the agents whose input poses stopped."""
        sc, tracker = self.scenario, self.tracker
        if silent:
            hint = ('is every robot in view? (vision: /vision/diagnostics)' if self.rig.camera
                    else 'is the pose source running?')
            return f'{sc.name}: no pose for > 1 s of agent(s) {", ".join(map(str, silent))}: {hint}'
        tick = tracker.last.tick if tracker.last else 0
        err = float(np.max(tracker.last.position_error)) if tracker.last else float('nan')
        rate = tick / elapsed if elapsed > 0 else 0.0
        return (f'{sc.name}: tick {tick}  worst error {err:.3f} m '
                f'({float(m_to_px(err, sc.metres_per_pixel)):.1f} px)  {rate:.0f} ticks/s')
