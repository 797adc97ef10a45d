"""Some agents of a run on this machine: ``iocs host``, for one small computer per robot.

The main machine runs ``iocs run SCENARIO --remote-agents 2,3 --interface eth0`` (the referee, the
pose source, the other agents, the recorder and the judge); each robot computer runs
``iocs host --agents 2 --domain-id D --interface wlan0``. The host joins domain D with the given
discovery settings, waits for the run's resolved scenario on the referee's latched
``/iocs/scenario`` (so both sides always run the same scenario, overrides included, and no file is
copied), and starts its agents exactly as the orchestrator would (the rig's module and parameters
for ``--hardware``/``--camera``). It watches them: an agent that dies is restarted with
``--restart`` (it rejoins from its current pose), and when the run's referee leaves the graph (the
run ended, or this machine was cut off for longer than the DDS lease) the agents are stopped; then
the host waits for the next run (or exits with ``--once``).

Free-running runs measure ages against this machine's clock, so it must agree with the pose
source's (chrony/NTP); the host says so when poses arrive stamped in its future or much later than
their stamps.
"""

from __future__ import annotations

import dataclasses
import os
import re
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import rclpy
import yaml
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from iocs_agent import names, qos
from iocs_agent.conversions import stamp_to_ns
from iocs_agent.graph import PublisherWatch
from iocs_agent.scenario import Scenario, ScenarioError, load_scenario, scenario_from_yaml
from iocs_agent.spin import StopSignals
from iocs_bringup.processes import (
    Child,
    Discovery,
    node_argv,
    participant_environment,
    scoped_environment,
    stop_children,
    stop_children_hurried_by,
)
from iocs_bringup.rig import ProcessSpec, Rig, RigError, RigOptions, backend_for, ros_parameters
from iocs_bringup.rig import rig_for as build_rig

GONE_SECONDS = 2.0  # s the referee must be absent from the graph before the run counts as over
CLOCK_SAMPLES = 100  # poses whose delivery delay is looked at, once per run
CLOCK_WARN_AHEAD = 0.01  # s: a pose stamped this far in this machine's future means the clocks disagree
CLOCK_WARN_LATE = 0.1  # s: the fastest pose arriving this late means an offset clock or a slow network


class HostError(RuntimeError):
    """The host cannot serve a run (bad agent ids, a stranger's scenario, ...)."""


@dataclass(frozen=True)
class HostOptions:
    """What ``iocs host`` was asked to do.

    Attributes:
        agents: the agents this machine runs.
        domain_id: the run's ROS_DOMAIN_ID.
        discovery: how to find the run (range, interface or discovery server).
        name: this host's name in logs and node names (default: the machine's host name).
        scenario_file: use this scenario instead of waiting for the run's ``/iocs/scenario``.
        hardware, camera, camera_file, hardware_file: the run's backend (as given to ``iocs run``):
            the agents' parameters (e.g. who may publish their poses) depend on it.
        output_dir: where the host's run directories (scenario, params, logs) are created.
        once: exit after one run instead of waiting for the next.
        restart: restart an agent process that dies.
        wait_timeout: give up waiting for a run after this many seconds (None: wait until Ctrl-C).
        agent_parameters: extra ROS parameters of this host's agents (e.g. ``stale_after``).
    """

    agents: tuple[int, ...]
    domain_id: int
    discovery: Discovery = field(default_factory=Discovery)
    name: str = ''
    scenario_file: Path | None = None
    hardware: str = 'sim'
    camera: bool = False
    camera_file: str | Path | None = None
    hardware_file: str | Path | None = None
    output_dir: Path = Path('runs')
    once: bool = False
    restart: bool = False
    wait_timeout: float | None = None
    agent_parameters: dict[str, Any] = field(default_factory=dict)


def host_name(name: str = '') -> str:
    """A ROS-safe name for this host: ``name`` or the machine's host name, [A-Za-z0-9_] only."""
    raw = name or socket.gethostname() or 'host'
    clean = re.sub(r'[^A-Za-z0-9_]', '_', raw)
    return clean if clean[0].isalpha() else f'h_{clean}'


def agent_specs(scenario: Scenario, options: HostOptions, run_dir: Path) -> list[ProcessSpec]:
    """The processes of this host's agents, as the orchestrator's rig has them for the same backend.

    Raises:
        HostError: an agent id that is not one of the scenario's agents.
    """
    unknown = sorted(set(options.agents) - set(range(scenario.num_agents)))
    if unknown:
        raise HostError(f'agents {unknown} are not agents of {scenario.name} (0..{scenario.num_agents - 1})')
    from iocs_bringup.orchestrator import _camera_settings, _hardware

    backend = backend_for(options.hardware, options.camera)
    rig_options = RigOptions(run_dir, record=False, camera=_camera_settings(backend, options.camera_file),
                             hardware=_hardware(backend, options.hardware_file, scenario.num_agents))
    rig = build_rig(scenario, backend, rig_options)
    return [dataclasses.replace(p, parameters={**p.parameters, **options.agent_parameters}) for p in rig.processes
            if p.role == 'agent' and int(p.parameters['agent_id']) in options.agents]


class _HostNode(Node):
    """This host's eyes on the run: the scenario, the referee's presence, the pose clock."""

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(f'iocs_host_{name}', **kwargs)
        self.scenario_text: str | None = None
        self.delays: list[float] = []  # s, pose arrival (this clock) - stamp (the pose source's clock)
        self._scenario_sub = None
        self._pose_sub = None
        self.watch = PublisherWatch(self)

    def listen_for_scenario(self) -> None:
        if self._scenario_sub is not None:
            self.destroy_subscription(self._scenario_sub)
        self.scenario_text = None
        self._scenario_sub = self.create_subscription(String, names.SCENARIO_TOPIC, self._on_scenario, qos.GOAL_QOS)

    def _on_scenario(self, msg: String) -> None:
        self.scenario_text = msg.data

    def sample_pose_clock(self, agent: int) -> None:
        if self._pose_sub is not None:
            self.destroy_subscription(self._pose_sub)
        self.delays = []
        self._pose_sub = self.create_subscription(PoseStamped, names.pose_topic(agent), self._on_pose,
                                                  qos.subscriber_qos('free'))

    def _on_pose(self, msg: PoseStamped) -> None:
        if len(self.delays) < CLOCK_SAMPLES:
            self.delays.append((self.get_clock().now().nanoseconds - stamp_to_ns(msg.header.stamp)) / 1e9)

    def referee_present(self) -> bool:
        return (names.REFEREE_NODE, '/') in set(self.get_node_names_and_namespaces())


def clock_advice(delays: list[float]) -> str:
    """What the delivery delays of poses (arrival on this clock - stamp) say about the clocks ('' if fine)."""
    if len(delays) < CLOCK_SAMPLES:
        return ''
    fastest = min(delays)
    if fastest < -CLOCK_WARN_AHEAD:
        return (f'poses arrive stamped up to {-fastest:.3f} s in this machine\'s future: its clock is behind the '
                'pose source\'s; synchronise the clocks (chrony/NTP), agents refuse stamps more than 0.5 s ahead')
    if fastest > CLOCK_WARN_LATE:
        return (f'the fastest pose arrived {fastest:.3f} s after its stamp: this clock is ahead of the pose '
                'source\'s or the network is slow; agents stop on inputs older than stale_after (0.25 s)')
    return ''


class Host:
    """Serves runs until Ctrl-C (or one run with ``once``)."""

    def __init__(self, options: HostOptions, show: Callable[[str], None]) -> None:
        self.options = options
        self.show = show
        self.name = host_name(options.name)
        stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
        self.dir = Path(options.output_dir) / f'host-{self.name}-{stamp}-{os.getpid()}'
        self.dir.mkdir(parents=True)
        self.env = options.discovery.environment(options.domain_id, self.dir)
        self.children: list[tuple[ProcessSpec, Child]] = []
        self.restarts: dict[str, int] = {}
        self.runs = 0
        self.signals = StopSignals()  # SIGINT/SIGTERM: KeyboardInterrupt after the executor's wait (_spin)

    def _say(self, text: str) -> None:
        self.show(f'iocs host {self.name}: {text}')

    def serve(self) -> int:
        """Serve runs; returns the exit code (0 after ``once`` or Ctrl-C, 2 when no run came in time)."""
        opts = self.options
        context = rclpy.Context()
        with self.signals:
            with scoped_environment(participant_environment(self.env)):
                rclpy.init(context=context, domain_id=opts.domain_id,
                           signal_handler_options=SignalHandlerOptions.NO)
            node: _HostNode | None = None
            try:
                node = _HostNode(self.name, context=context)
                executor = rclpy.executors.SingleThreadedExecutor(context=context)
                executor.add_node(node)
                self._say(f'agents {",".join(map(str, opts.agents))}, ROS_DOMAIN_ID={opts.domain_id}, '
                          f'{opts.discovery.describe()}')
                while True:
                    self.signals.check()
                    text = self._wait_for_scenario(node, executor)
                    if text is None:
                        return 2
                    self._serve_run(node, executor, text)
                    if opts.once:
                        return 0
            except KeyboardInterrupt:
                self._say('interrupted')
                return 0
            finally:
                stop_children_hurried_by(self.signals, [c for _, c in self.children])
                self.children.clear()
                if node is not None:
                    node.destroy_node()
                rclpy.try_shutdown(context=context)

    def _wait_for_scenario(self, node: _HostNode, executor: Any) -> str | None:
        opts = self.options
        if opts.scenario_file is not None:
            if self.runs:
                return None if opts.once else self._wait_for_referee_again(node, executor)
            return yaml.safe_dump(load_scenario(opts.scenario_file).raw, sort_keys=False)
        node.listen_for_scenario()
        self._say(f'waiting for a run (its scenario on {names.SCENARIO_TOPIC})')
        started = time.monotonic()
        referee = {names.full_node_name(names.REFEREE_NODE)}
        while True:
            self._spin(executor)
            if node.scenario_text is not None:
                strangers = node.watch.strangers(names.SCENARIO_TOPIC, referee)
                if strangers:
                    raise HostError(f'{strangers[0]} publishes {names.SCENARIO_TOPIC}: only the referee may')
                if node.referee_present():
                    return node.scenario_text
            if opts.wait_timeout is not None and time.monotonic() - started > opts.wait_timeout:
                self._say(f'no run appeared on ROS_DOMAIN_ID {opts.domain_id} within {opts.wait_timeout:.0f} s '
                          f'({opts.discovery.describe()}): is `iocs run ... --remote-agents` running, with the same '
                          'domain and network?')
                return None

    def _wait_for_referee_again(self, node: _HostNode, executor: Any) -> str:
        while not node.referee_present():
            self._spin(executor)
        return yaml.safe_dump(load_scenario(self.options.scenario_file).raw, sort_keys=False)

    def _serve_run(self, node: _HostNode, executor: Any, text: str) -> None:
        opts = self.options
        scenario = scenario_from_yaml(text, source=names.SCENARIO_TOPIC)
        self.runs += 1
        run_dir = self.dir / f'run{self.runs}-{scenario.name}'
        (run_dir / 'logs').mkdir(parents=True)
        scenario_file = (run_dir / 'scenario.yaml').resolve()
        scenario_file.write_text(text)
        specs = agent_specs(scenario, opts, run_dir)
        params_file = run_dir / 'params.yaml'
        params = ros_parameters(_only(specs), scenario_file, None)
        params_file.write_text(yaml.safe_dump(params, sort_keys=False))
        for spec in specs:
            self.children.append((spec, self._spawn(spec, params_file, run_dir, f'{spec.name}.log')))
        self._say(f'run {self.runs}: {scenario.name} ({scenario.run.mode}): started '
                  f'{", ".join(s.name for s in specs)} (logs in {run_dir / "logs"})')
        if scenario.run.mode == 'free':
            node.sample_pose_clock(opts.agents[0])
        advised = False
        gone_since: float | None = None
        while True:
            self._spin(executor)
            self._check_children(params_file, run_dir)
            if not advised and scenario.run.mode == 'free' and len(node.delays) >= CLOCK_SAMPLES:
                advised = True
                advice = clock_advice(node.delays)
                if advice:
                    self._say(advice)
            if node.referee_present():
                gone_since = None
            elif gone_since is None:
                gone_since = time.monotonic()
            elif time.monotonic() - gone_since > GONE_SECONDS:
                self._say(f'run {self.runs} is over (the referee left the graph): stopping the agents')
                stop_children([c for _, c in self.children])
                self.children.clear()
                return

    def _spin(self, executor: Any) -> None:
        """One wait of the executor (up to 0.1 s), then KeyboardInterrupt if a signal came meanwhile."""
        executor.spin_once(timeout_sec=0.1)
        self.signals.check()

    def _spawn(self, spec: ProcessSpec, params_file: Path, run_dir: Path, log: str) -> Child:
        return Child(spec.name, node_argv(spec.module, params_file, spec.namespace), self.env, run_dir / 'logs' / log)

    def _check_children(self, params_file: Path, run_dir: Path) -> None:
        for k, (spec, child) in enumerate(self.children):
            if child.alive():
                continue
            code = child.proc.returncode
            if self.options.restart:
                count = self.restarts[spec.name] = self.restarts.get(spec.name, 0) + 1
                child.log.close()
                self.children[k] = (spec, self._spawn(spec, params_file, run_dir, f'{spec.name}.restart{count}.log'))
                self._say(f'{spec.name} exited with code {code}; restarted ({count})')
            else:
                self._say(f'{spec.name} exited with code {code}; its log ({child.log_path}) ends:\n{child.tail()}')
                child.log.close()
                self.children.pop(k)
            return


def _only(specs: list[ProcessSpec]) -> Rig:
    """A rig of just these processes, for :func:`iocs_bringup.rig.ros_parameters`."""
    return Rig('host', tuple(specs), {}, {}, ())


def serve(options: HostOptions, show: Callable[[str], None]) -> int:
    """Run ``iocs host``; returns its exit code.

    Raises:
        ValueError: bad options (no agents, an unknown interface, a backend that does not exist).
    """
    if not options.agents:
        raise ValueError('iocs host needs --agents (e.g. --agents 1,2)')
    try:
        return Host(options, show).serve()
    except (HostError, RigError, ScenarioError) as exc:
        raise ValueError(str(exc)) from None
