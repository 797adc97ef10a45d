"""Start, watch and stop a whole run: the simulator, one process per agent and the recorder.

What stands in for camera and robots is chosen by ``hardware`` and ``camera``: the simulator
publishing ideal poses (default); the simulator, a rendered camera and the vision node
(``camera=True``); emulated e-pucks; or real e-pucks seen by the vision node.

Use it from the command line (``iocs run``) or from Python::

    from iocs_bringup.orchestrator import run
    result = run('config/scenarios/paper_static.yaml', overrides=['run.mode=free'])
    print(result.converged, result.converged_tick, result.bag_path)

Every child gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (unless overridden) and the run's own
``ROS_DOMAIN_ID``. The run stops on convergence, after ``run.max_ticks``, on ``run.wall_timeout``,
when a child dies, or on Ctrl-C/SIGTERM; on every path every child is ended (SIGINT, then SIGKILL
after a grace period) and the bag is closed last.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import rclpy
import yaml
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from iocs_agent import names
from iocs_agent.scenario import Scenario, load_scenario, write_resolved
from iocs_agent.units import m_to_px
from iocs_bringup.monitor import MonitorNode
from iocs_bringup.processes import Child, DomainError, claim_domain, ros_environment, scoped_environment, stop_children
from iocs_bringup.recorder import NODE_NAME as RECORDER_NODE
from iocs_bringup.tracker import ConvergenceTracker
from iocs_vision.config import CameraConfig, CameraConfigError, load_camera_config

EXIT_CONVERGED = 0
EXIT_NOT_CONVERGED = 1
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
DRAIN_SECONDS = 0.5  # s between the end of a run and stopping its processes, for the recorder
CONFIG_DIR = Path(__file__).resolve().parents[3] / 'config'


class RunError(RuntimeError):
    """The run could not be started or a process failed."""


@dataclass
class RunResult:
    """What a run gives back, also written as ``summary.json`` in the run directory."""

    scenario: str
    mode: str
    reason: str  # converged | max_ticks | wall_timeout | interrupted | error: ...
    converged: bool
    converged_tick: int | None
    ticks: int
    wall_time: float
    run_dir: str
    bag_path: str | None
    domain_id: int
    phase_ticks: dict[int, int] = field(default_factory=dict)
    max_excursion_m: float = 0.0
    at_convergence: dict[str, Any] | None = None
    final: dict[str, Any] | None = None
    metres_per_pixel: float = 1.0
    run_time: float = 0.0  # s from the start of tick 0 to the end
    cpu_seconds: dict[str, float] = field(default_factory=dict)  # user + system CPU of each child

    @property
    def exit_code(self) -> int:
        if self.reason == 'interrupted':
            return EXIT_INTERRUPTED
        if self.reason.startswith('error'):
            return EXIT_ERROR
        return EXIT_CONVERGED if self.converged else EXIT_NOT_CONVERGED


def recorded_topics(num_agents: int, mode: str) -> dict[str, str]:
    """Topic -> type of everything a run records."""
    out = {names.GOAL_TOPIC: 'iocs_msgs/msg/FormationGoal', names.SCENARIO_TOPIC: 'std_msgs/msg/String'}
    if mode == 'lockstep':
        out[names.CLOCK_TOPIC] = 'rosgraph_msgs/msg/Clock'
    for i in range(num_agents):
        out[names.pose_topic(i)] = 'geometry_msgs/msg/PoseStamped'
        out[names.state_topic(i)] = 'iocs_msgs/msg/AgentState'
        out[names.cmd_topic(i)] = 'geometry_msgs/msg/Twist'
    return out


def _ros_params_file(path: Path, scenario_file: Path, scenario: Scenario, bag_path: Path | None,
                     record: dict[str, str]) -> Path:
    params: dict[str, Any] = {'/**': {'ros__parameters': {'scenario_file': str(scenario_file)}}}
    for i in range(scenario.num_agents):
        params[f'{names.agent_namespace(i)}/iocs_agent'] = {'ros__parameters': {'agent_id': i}}
    if bag_path is not None:
        params[f'/{RECORDER_NODE}'] = {'ros__parameters': {
            'bag_path': str(bag_path), 'topics': [f'{t}={m}' for t, m in record.items()], 'flush_period': 0.5}}
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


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
    view_port: int | None = None,
    hardware: str = 'sim',
    hardware_file: str | Path | None = None,
    camera: bool = False,
    camera_file: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> RunResult:
    """Run a scenario end to end and return its result.

    Args:
        scenario_path: the scenario YAML.
        overrides: ``section.key=value`` changes to the scenario (e.g. ``control.iocs=false``).
        output_dir: where the run directory (scenario, params, logs, bag, summary) is created.
        domain_id: ROS_DOMAIN_ID of the run; default: a domain nobody on this machine uses.
        discovery_range: ROS_AUTOMATIC_DISCOVERY_RANGE; keep LOCALHOST on shared machines.
        record: write a bag.
        seed: initial-pose seed, overriding the scenario's.
        startup_timeout: seconds to wait for every node to come up.
        stop_on_convergence: stop at convergence (else run to ``run.max_ticks``, e.g. to benchmark).
        view_port: also start the live view (markers and a web page on http://127.0.0.1:PORT/).
        hardware: what stands in for camera and robots: ``sim`` (the kinematic simulator),
            ``emulated`` (e-puck emulators on ptys, one bridge process per robot, free-running) or
            ``epuck`` (real robots from ``hardware_file``, poses from the vision node).
        hardware_file: the robots of ``epuck`` (default config/hardware/epuck.yaml).
        camera: with ``sim``: close the loop through a rendered camera and the vision node
            (sim -> frames -> vision -> agents), free-running, with colliding robot bodies; the
            true poses are recorded on ``/sim/truth/agent_<i>/pose``. With ``epuck`` the vision node
            always runs; ``camera_file`` names its camera.
        camera_file: camera settings (iocs_vision.config); default config/camera/rendered.yaml
            (sim) or config/camera/webcam.yaml (epuck); ``'external'`` with ``epuck``: start no
            vision node and wait for someone else's poses on ``/agent_<i>/pose``.
        progress: called with a one-line status about once a second; default: stderr.

    Raises:
        ScenarioError: the scenario is invalid (nothing was started).
    """
    if hardware not in ('sim', 'emulated', 'epuck'):
        raise ValueError(f"hardware must be 'sim', 'emulated' or 'epuck', got {hardware!r}")
    if camera and hardware == 'emulated':
        raise ValueError('camera=True works with the simulator (sim) or real robots (epuck), not emulated ones')
    if hardware != 'sim' or camera:
        overrides = [*overrides, 'run.mode=free']  # real time: the emulated wheels turn with the clock
    if hardware == 'sim' and camera:
        overrides = [*overrides, 'run.sim_collisions=true']  # markers of robots that overlap hide each other
    scenario = load_scenario(scenario_path, overrides)
    vision = _camera_settings(hardware, camera, camera_file)
    links = None
    if hardware == 'epuck':
        from epuck_bridge.config import load_hardware
        default = CONFIG_DIR / 'hardware' / 'epuck.yaml'
        links = load_hardware(hardware_file or default, scenario.num_agents)
    show = progress or _stderr_progress(sys.stderr)
    try:
        claim = claim_domain(domain_id)
    except DomainError as exc:
        raise ValueError(str(exc)) from None
    domain = claim.domain_id
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    run_dir = Path(output_dir) / f'{scenario.name}-{stamp}-{os.getpid()}'
    (run_dir / 'logs').mkdir(parents=True)
    scenario_file = write_resolved(scenario, run_dir / 'scenario.yaml')
    mode = scenario.run.mode
    record_topics = recorded_topics(scenario.num_agents, mode)
    if hardware != 'sim':
        record_topics.update({f'{names.agent_namespace(i)}/odom': 'nav_msgs/msg/Odometry'
                              for i in range(scenario.num_agents)})
    if vision is not None:
        record_topics[names.VISION_DIAGNOSTICS] = 'diagnostic_msgs/msg/DiagnosticArray'
    if hardware == 'sim' and vision is not None:
        record_topics.update({names.truth_topic(i): 'geometry_msgs/msg/PoseStamped'
                              for i in range(scenario.num_agents)})
    bag_path = run_dir / 'bag' if record else None
    params_file = _ros_params_file(run_dir / 'params.yaml', scenario_file.resolve(), scenario,
                                   bag_path.resolve() if bag_path else None, record_topics)

    env = ros_environment(domain, discovery_range)

    py = sys.executable
    ros_args = ['--ros-args', '--params-file', str(params_file)]
    sim_args = ros_args + (['-p', f'seed:={seed}'] if seed is not None else [])
    specs: list[tuple[str, list[str]]] = []
    if record:
        specs.append(('recorder', [py, '-m', 'iocs_bringup.recorder', *ros_args]))
    devices_file = run_dir / 'devices.yaml'
    if hardware == 'sim':
        specs.append(('sim', [py, '-m', 'iocs_sim.node', *sim_args,
                              *(['-p', f'pose_prefix:={names.TRUTH_PREFIX}'] if vision is not None else [])]))
        if vision is not None:
            specs.append(('camera', [py, '-m', 'iocs_vision.camera', *ros_args,
                                     *_parameter_args(vision.camera_parameters())]))
    else:
        specs.append(('fleet', [py, '-m', 'epuck_bridge.fleet', *ros_args, '-p',
                                f'devices_file:={devices_file.resolve()}', '-p',
                                f'emulate:={str(hardware == "emulated").lower()}']))
    if vision is not None:
        specs.append(('vision', [py, '-m', 'iocs_vision.node', *ros_args,
                                 *_parameter_args(vision.vision_parameters())]))
    if view_port is not None:
        specs.append(('view', [py, '-m', 'iocs_bringup.live', '--ros-args', '-p', f'port:={view_port}']))
    for i in range(scenario.num_agents):
        specs.append((f'agent_{i}', [py, '-m', 'iocs_agent.node', *ros_args, '-r',
                                     f'__ns:={names.agent_namespace(i)}']))

    tracker = ConvergenceTracker(scenario.formation, scenario.control, scenario.run.convergence_box,
                                 scenario.run.max_ticks, scenario.arena)
    context = rclpy.Context()
    # This process joins the run's graph too (the monitor): same domain and discovery range.
    with scoped_environment({'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery_range, 'ROS_DOMAIN_ID': str(domain)}):
        rclpy.init(context=context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    children: list[Child] = []
    monitor: MonitorNode | None = None
    started = time.monotonic()
    reason = 'error: not started'
    ticking = None
    cpu: dict[str, float] = {}
    previous_sigterm = _raise_on_sigterm()
    try:
        monitor = MonitorNode(tracker, mode, context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(monitor)
        for name, argv in specs:
            children.append(Child(name, argv, env, run_dir / 'logs' / f'{name}.log'))
        if hardware != 'sim':
            for name, argv in _bridge_specs(devices_file, children, scenario.num_agents, startup_timeout, links):
                children.append(Child(name, argv, env, run_dir / 'logs' / f'{name}.log'))
        if hardware == 'epuck' and vision is None:
            show(f'{scenario.name}: waiting for an external camera: poses on /agent_<i>/pose')
        show(f'{scenario.name}: started {len(children)} processes (ROS_DOMAIN_ID={domain}), waiting for the graph')
        if view_port is not None:
            show(f'{scenario.name}: live view on http://127.0.0.1:{view_port}/')
        _wait_for_graph(monitor, executor, children, scenario.num_agents, list(record_topics) if record else [],
                        startup_timeout, hardware, vision is not None)
        _call_start(monitor, executor, children)
        ticking = time.monotonic()
        reason = _watch(monitor, executor, children, tracker, scenario, show, stop_on_convergence)
    except KeyboardInterrupt:
        reason = 'interrupted'
    except RunError as exc:
        reason = f'error: {exc}'
    finally:
        run_time = time.monotonic() - ticking if ticking is not None else 0.0
        cpu = {c.name: c.cpu_seconds() for c in children}
        if record and reason in ('converged', 'max_ticks'):
            # The recorder may be a few messages behind; they are lost once their publishers exit.
            # (In lock-step the sim holds at its last tick meanwhile.)
            time.sleep(DRAIN_SECONDS)
        stop_children(children, last=('recorder',))
        if monitor is not None:
            monitor.destroy_node()
        rclpy.try_shutdown(context=context)
        claim.release()
        signal.signal(signal.SIGTERM, previous_sigterm)
    wall = time.monotonic() - started
    result = RunResult(
        scenario=scenario.name,
        mode=mode,
        reason=reason,
        converged=tracker.converged_tick is not None,
        converged_tick=tracker.converged_tick,
        ticks=tracker.last.tick if tracker.last else 0,
        wall_time=wall,
        run_dir=str(run_dir),
        bag_path=str(bag_path) if bag_path else None,
        domain_id=domain,
        phase_ticks=dict(tracker.phase_ticks),
        max_excursion_m=tracker.max_excursion,
        at_convergence=tracker.converged.as_dict() if tracker.converged else None,
        final=tracker.last.as_dict() if tracker.last else None,
        metres_per_pixel=scenario.metres_per_pixel,
        run_time=run_time,
        cpu_seconds=cpu,
    )
    (run_dir / 'summary.json').write_text(json.dumps(asdict(result), indent=2))
    return result


def _camera_settings(hardware: str, camera: bool, camera_file: str | Path | None) -> CameraConfig | None:
    """The vision node's camera of this run, or None when no vision node is started."""
    if hardware == 'emulated' or (hardware == 'sim' and not camera):
        return None
    if hardware == 'epuck' and str(camera_file) == 'external':
        return None
    default = CONFIG_DIR / 'camera' / ('rendered.yaml' if hardware == 'sim' else 'webcam.yaml')
    settings = load_camera_config(camera_file or default)
    if hardware == 'sim' and settings.source != 'topic':
        raise CameraConfigError(f'{camera_file or default}: source: the rendered camera needs source: topic, '
                                f'got {settings.source!r}')
    return settings


def _parameter_args(parameters: dict[str, Any]) -> list[str]:
    """``-p name:=value`` arguments (values as YAML, so that strings stay strings)."""
    out = []
    for name, value in parameters.items():
        text = yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('...').strip()
        out += ['-p', f'{name}:={text}']
    return out


def _raise_on_sigterm() -> Any:
    """SIGTERM ends a run like Ctrl-C (only possible in the main thread)."""
    def handler(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt
    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:
        return signal.getsignal(signal.SIGTERM)


def _check_children(children: list[Child]) -> None:
    for child in children:
        if not child.alive():
            raise RunError(f'{child.name} exited with code {child.proc.returncode}; '
                           f'its log ({child.log_path}) ends:\n{child.tail()}')


def _bridge_specs(devices_file: Path, children: list[Child], n: int, timeout: float,
                  links: Any = None) -> list[tuple[str, list[str]]]:
    """One bridge process per robot: on the pty the emulated fleet wrote for it, or as configured."""
    if links is not None:
        devices = {f'agent_{r.agent}': r.device for r in links.robots}
        extra = ['-p', f'command_rate:={links.command_rate}', '-p', f'watchdog:={links.watchdog}',
                 '-p', f'max_steps_per_second:={links.max_steps_per_second}']
    else:
        deadline = time.monotonic() + timeout
        while not devices_file.exists():
            _check_children(children)
            if time.monotonic() > deadline:
                raise RunError(f'the emulated fleet did not write {devices_file}')
            time.sleep(0.05)
        devices = yaml.safe_load(devices_file.read_text())
        extra = ['-p', 'command_rate:=50.0']
    return [(f'bridge_{i}', [sys.executable, '-m', 'epuck_bridge.node', '--ros-args', '-r',
                             f'__ns:={names.agent_namespace(i)}', '-p', f'device:={devices[f"agent_{i}"]}', *extra])
            for i in range(n)]


def _wait_for_graph(monitor: MonitorNode, executor: Any, children: list[Child], n: int,
                    record_topics: list[str], timeout: float, hardware: str = 'sim', vision: bool = False) -> None:
    """Until every node is up and the recorder has subscribed to every topic."""
    expected = {('iocs_agent', names.agent_namespace(i)) for i in range(n)}
    if vision:
        expected.add(('iocs_vision', '/'))
    if hardware == 'sim':
        expected.add(('iocs_sim', '/'))
        if vision:
            expected.add(('iocs_camera', '/'))
    else:
        expected.add(('iocs_emulated_fleet', '/'))
        expected |= {('epuck_bridge', names.agent_namespace(i)) for i in range(n)}
    pose_topics = [names.pose_topic(i) for i in range(n)]
    deadline = time.monotonic() + timeout
    while True:
        executor.spin_once(timeout_sec=0.05)
        _check_children(children)
        missing = expected - set(monitor.get_node_names_and_namespaces())
        unrecorded = [t for t in record_topics
                      if not any(i.node_name == RECORDER_NODE for i in monitor.get_subscriptions_info_by_topic(t))]
        no_camera = [t for t in pose_topics
                     if hardware == 'epuck' and not monitor.get_publishers_info_by_topic(t)]
        if not missing and not unrecorded and not no_camera:
            return
        if time.monotonic() > deadline:
            raise RunError(f'not up after {timeout:.0f} s: nodes {sorted(missing)}, '
                           f'unrecorded topics {unrecorded[:5]}, no pose publisher on {no_camera[:5]}')


def _call_start(monitor: MonitorNode, executor: Any, children: list[Child]) -> None:
    client = monitor.create_client(Trigger, names.START_SERVICE)
    deadline = time.monotonic() + 30.0
    while not client.service_is_ready():
        executor.spin_once(timeout_sec=0.05)
        _check_children(children)
        if time.monotonic() > deadline:
            raise RunError(f'{names.START_SERVICE} did not appear')
    future = client.call_async(Trigger.Request())
    while not future.done():
        executor.spin_once(timeout_sec=0.05)
        _check_children(children)
        if time.monotonic() > deadline:
            raise RunError(f'{names.START_SERVICE} did not answer')
    if not future.result().success:
        raise RunError(f'the simulator refused to start: {future.result().message}')


def _watch(monitor: MonitorNode, executor: Any, children: list[Child], tracker: ConvergenceTracker,
           scenario: Scenario, show: Callable[[str], None], stop_on_convergence: bool) -> str:
    t0 = time.monotonic()
    next_report = t0 + 1.0
    while True:
        executor.spin_once(timeout_sec=0.02)
        if tracker.done and (stop_on_convergence or tracker.out_of_ticks):
            show(_progress_line(scenario, tracker, time.monotonic() - t0, []))
            return 'converged' if stop_on_convergence and tracker.converged_tick is not None else 'max_ticks'
        _check_children(children)
        now = time.monotonic()
        if now - t0 > scenario.run.wall_timeout:
            return 'wall_timeout'
        if now >= next_report:
            show(_progress_line(scenario, tracker, now - t0, monitor.silent_agents(now, since=t0)))
            next_report = now + 1.0


def _progress_line(scenario: Scenario, tracker: ConvergenceTracker, elapsed: float, silent: list[int]) -> str:
    """One status line; names the agents whose poses stopped (a camera that lost them, a dead robot)."""
    if silent:
        return (f'{scenario.name}: no pose for > 1 s of agent(s) {", ".join(map(str, silent))}: is every robot '
                f'in view? (vision: /vision/diagnostics)')
    tick = tracker.last.tick if tracker.last else 0
    err = float(np.max(tracker.last.position_error)) if tracker.last else float('nan')
    rate = tick / elapsed if elapsed > 0 else 0.0
    return (f'{scenario.name}: tick {tick}  worst error {err:.3f} m '
            f'({float(m_to_px(err, scenario.metres_per_pixel)):.1f} px)  {rate:.0f} ticks/s')
