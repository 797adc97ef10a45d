"""What a run starts, as data: the processes of each backend, their parameters and what is recorded.

A *backend* says what stands in for the camera and the robots (see :data:`BACKENDS`):

===============  ==========================================================================
``sim``          the kinematic simulator publishes ideal poses (the paper's setting)
``sim+camera``   the simulator's true poses -> rendered camera -> vision node -> agents
``emulated``     e-puck emulators on ptys (their own camera) + one bridge per robot
``epuck``        real e-pucks (hardware file) + the vision node on a real camera
===============  ==========================================================================

:func:`rig_for` turns a scenario and a backend into a :class:`Rig`: one :class:`ProcessSpec` per
process (module, node name, namespace, ROS parameters), the topics to record, which node must
publish each safety-relevant topic, and which pose topics tell the truth. It is pure (no ROS, no
processes): the orchestrator starts what it says, and the rig is unit-tested without a graph.
Adding a backend is one entry in :data:`BACKENDS` and, if it needs new processes, one builder.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iocs_agent import names
from iocs_agent.names import full_node_name
from iocs_agent.scenario import Scenario

# LOCALHOST discovery of the Fast DDS in the wheels matches at most this many participants.
LOCALHOST_PARTICIPANT_LIMIT = 32


def config_dir() -> Path:
    """``$IOCS_CONFIG_DIR``, else the repository's ``config/`` (this file is src/iocs_bringup/iocs_bringup/)."""
    env = os.environ.get('IOCS_CONFIG_DIR')
    return Path(env) if env else Path(__file__).resolve().parents[3] / 'config'


class RigError(ValueError):
    """A backend or option that cannot be put together (unknown backend, missing camera file...)."""


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of a run, running one ROS node.

    Attributes:
        name: the process's name in logs and messages (``sim``, ``agent_2``, ``bridge_0``...).
        module: the Python module run as ``python -m module``.
        node: the node's name (``iocs_agent.names``).
        namespace: the node's namespace (``/agent_<i>`` for per-agent nodes).
        parameters: the node's ROS parameters (written to the run's params.yaml).
        start_after: paths that must exist before the process is started (e.g. an emulated robot's pty).
        role: what the process is for: ``agent``, ``pose_source``, ``referee``, ``recorder``, ``bridge``,
            ``camera``, ``vision`` or ``view``.
        device: the robot device a bridge drives (for the dead-man stop when the bridge dies).
    """

    name: str
    module: str
    node: str
    namespace: str = '/'
    parameters: Mapping[str, Any] = field(default_factory=dict)
    start_after: tuple[Path, ...] = ()
    role: str = ''
    device: str = ''

    @property
    def full_name(self) -> str:
        """The node's fully qualified name (``/agent_0/iocs_agent``, ``/iocs_sim``)."""
        return full_node_name(self.node, self.namespace)


@dataclass(frozen=True)
class Rig:
    """Everything a run starts and watches.

    Attributes:
        backend: the backend's name.
        processes: the child processes, in start order.
        record_topics: topic -> message type of everything the recorder writes.
        publishers: topic -> the fully qualified names of the only nodes allowed to publish it.
        truth_topics: per agent, the pose topic that tells where the robot really is (the simulator's
            or the emulator's truth where one exists, else the pose source's), judged by the monitor.
        camera: a vision node measures the poses (progress hints name the camera when poses stop).
        remote: nodes of the run that another machine starts (``iocs host``): waited for, not started.
    """

    backend: str
    processes: tuple[ProcessSpec, ...]
    record_topics: dict[str, str]
    publishers: dict[str, frozenset[str]]
    truth_topics: tuple[str, ...]
    camera: bool = False
    remote: tuple[ProcessSpec, ...] = ()

    def expected_nodes(self) -> set[tuple[str, str]]:
        """(node, namespace) of every node the run waits for, started here or on another machine."""
        return {(p.node, p.namespace) for p in (*self.processes, *self.remote)}

    @property
    def participants(self) -> int:
        """DDS participants of the run: one per process, plus the orchestrator's own monitor."""
        return len(self.processes) + 1

    def by_role(self, role: str) -> list[ProcessSpec]:
        return [p for p in self.processes if p.role == role]


@dataclass(frozen=True)
class RigOptions:
    """What a user chose beside the scenario and the backend.

    Attributes:
        run_dir: the run's directory (bag, devices, logs live below it).
        record: write a bag.
        seed: initial-pose seed of the simulated or emulated robots (None: the scenario's).
        view_port: start the live view on this port.
        camera: the vision node's settings (``iocs_vision.config.CameraConfig``), or None.
        hardware: the robots of the ``epuck`` backend (``epuck_bridge.config.Hardware``), or None.
        remote_agents: agents that another machine runs (``iocs host``): expected, not started here.
    """

    run_dir: Path
    record: bool = True
    seed: int | None = None
    view_port: int | None = None
    camera: Any = None
    hardware: Any = None
    remote_agents: tuple[int, ...] = ()


@dataclass(frozen=True)
class Backend:
    """One way of standing in for camera and robots.

    Attributes:
        name: as given to ``iocs run --hardware/--camera``.
        description: one line for ``--help`` and errors.
        scenario_overrides: scenario changes the backend needs (e.g. real time).
        camera_file: the default camera file (relative to config/camera) when a vision node runs, or ''.
        needs_camera: the vision node always runs (``epuck``) — else only with a camera file.
        build: adds the backend's pose source and robot processes to a rig under construction.
    """

    name: str
    description: str
    scenario_overrides: tuple[str, ...]
    camera_file: str
    build: Callable[[_Builder], None]
    needs_camera: bool = False


def backend_for(hardware: str = 'sim', camera: bool = False) -> Backend:
    """The backend of ``iocs run --hardware H [--camera]``. Raises RigError for a combination that does not exist."""
    name = hardware + ('+camera' if camera and hardware != 'epuck' else '')
    if name not in BACKENDS:
        known = ', '.join(sorted(BACKENDS))
        raise RigError(f'no backend {name!r} (hardware {hardware!r}, camera {camera}); known: {known}')
    return BACKENDS[name]


class _Builder:
    """Collects the processes, recorded topics and publisher rules of one rig."""

    def __init__(self, scenario: Scenario, options: RigOptions) -> None:
        self.scenario = scenario
        self.options = options
        self.n = scenario.num_agents
        self.processes: list[ProcessSpec] = []
        self.record: dict[str, str] = {}
        self.publishers: dict[str, set[str]] = {}
        self.truth: list[str] = [names.pose_topic(i) for i in range(self.n)]
        self.camera = False
        self.remote: list[ProcessSpec] = []

    def add(self, spec: ProcessSpec, publishes: tuple[str, ...] = ()) -> ProcessSpec:
        self.processes.append(spec)
        for topic in publishes:
            self.publishers.setdefault(topic, set()).add(spec.full_name)
        return spec

    def seed_parameters(self) -> dict[str, Any]:
        return {} if self.options.seed is None else {'seed': int(self.options.seed)}

    def rig(self, backend: str) -> Rig:
        return Rig(backend, tuple(self.processes), dict(self.record),
                   {t: frozenset(p) for t, p in self.publishers.items()}, tuple(self.truth), self.camera,
                   tuple(self.remote))


def _pose_topics(n: int) -> tuple[str, ...]:
    return tuple(names.pose_topic(i) for i in range(n))


def _build_sim(b: _Builder) -> None:
    b.add(ProcessSpec('sim', 'iocs_sim.node', names.SIM_NODE, parameters=b.seed_parameters(), role='pose_source'),
          publishes=(*_pose_topics(b.n), names.CLOCK_TOPIC))


def _build_sim_camera(b: _Builder) -> None:
    truth = tuple(names.truth_topic(i) for i in range(b.n))
    b.add(ProcessSpec('sim', 'iocs_sim.node', names.SIM_NODE,
                      parameters={**b.seed_parameters(), 'pose_prefix': names.TRUTH_PREFIX}, role='pose_source'),
          publishes=(*truth, names.CLOCK_TOPIC))
    b.add(ProcessSpec('camera', 'iocs_vision.camera', names.CAMERA_NODE,
                      parameters=b.options.camera.camera_parameters(), role='camera'),
          publishes=(names.CAMERA_IMAGE,))
    b.record.update({t: 'geometry_msgs/msg/PoseStamped' for t in truth})
    b.truth = list(truth)
    _add_vision(b)


def _add_vision(b: _Builder) -> None:
    b.add(ProcessSpec('vision', 'iocs_vision.node', names.VISION_NODE,
                      parameters=b.options.camera.vision_parameters(), role='vision'),
          publishes=(*_pose_topics(b.n), names.VISION_DIAGNOSTICS))
    b.record[names.VISION_DIAGNOSTICS] = 'diagnostic_msgs/msg/DiagnosticArray'
    b.camera = True


def _add_bridges(b: _Builder, devices: Mapping[int, str], parameters: Mapping[str, Any],
                 wait_for_devices: bool) -> None:
    for i in range(b.n):
        device = devices[i]
        b.add(ProcessSpec(f'bridge_{i}', 'epuck_bridge.node', names.BRIDGE_NODE, names.agent_namespace(i),
                          parameters={'device': device, **parameters},
                          start_after=(Path(device),) if wait_for_devices else (), role='bridge', device=device),
              publishes=(names.odom_topic(i),))
        b.record[names.odom_topic(i)] = 'nav_msgs/msg/Odometry'


def _build_emulated(b: _Builder) -> None:
    from epuck_bridge.emulated import device_link

    devices_dir = (b.options.run_dir / 'devices').resolve()
    b.add(ProcessSpec('robots', 'epuck_bridge.emulated', names.EMULATED_ROBOTS_NODE,
                      parameters={'devices_dir': str(devices_dir)}, role='pose_source'),
          publishes=_pose_topics(b.n))
    _add_bridges(b, {i: str(device_link(devices_dir, i)) for i in range(b.n)}, {'command_rate': 50.0}, True)


def _build_epuck(b: _Builder) -> None:
    hw = b.options.hardware
    if hw is None:
        raise RigError('the epuck backend needs a hardware file (the robots and their devices)')
    devices = {r.agent: r.device for r in hw.robots}
    _add_bridges(b, devices, {'command_rate': hw.command_rate, 'watchdog': hw.watchdog,
                              'max_steps_per_second': hw.max_steps_per_second}, False)
    if b.options.camera is not None:
        _add_vision(b)
    else:
        b.publishers.update({t: set() for t in _pose_topics(b.n)})  # someone else's camera: not checked


BACKENDS: dict[str, Backend] = {
    'sim': Backend('sim', 'the kinematic simulator publishes ideal poses', (), '', _build_sim),
    'sim+camera': Backend('sim+camera', 'simulator -> rendered camera -> vision node -> agents (free-running)',
                          ('run.mode=free', 'run.sim_collisions=true'), 'rendered.yaml', _build_sim_camera,
                          needs_camera=True),
    'emulated': Backend('emulated', 'e-puck emulators on ptys and one bridge per robot (free-running)',
                        ('run.mode=free',), '', _build_emulated),
    'epuck': Backend('epuck', 'real e-pucks from the hardware file, poses from the vision node (free-running)',
                     ('run.mode=free',), 'webcam.yaml', _build_epuck),
}


def rig_for(scenario: Scenario, backend: Backend | str, options: RigOptions) -> Rig:
    """The processes and topics of a run of ``scenario`` on ``backend`` (pure: nothing is started).

    Raises:
        RigError: a backend that needs a camera or hardware file got none, or the run needs more
            DDS participants than LOCALHOST discovery matches.
    """
    if isinstance(backend, str):
        if backend not in BACKENDS:
            raise RigError(f'no backend {backend!r}; known: {", ".join(sorted(BACKENDS))}')
        backend = BACKENDS[backend]
    if backend.needs_camera and options.camera is None:
        raise RigError(f'the {backend.name} backend needs camera settings')
    b = _Builder(scenario, options)
    n = b.n
    unknown = sorted(set(options.remote_agents) - set(range(n)))
    if unknown:
        raise RigError(f'remote agents {unknown} are not agents of {scenario.name} (0..{n - 1})')
    if options.record:
        b.add(ProcessSpec('recorder', 'iocs_bringup.recorder', names.RECORDER_NODE, role='recorder'))
    b.add(ProcessSpec('referee', 'iocs_bringup.referee', names.REFEREE_NODE, role='referee'),
          publishes=(names.GOAL_TOPIC, names.SCENARIO_TOPIC))
    backend.build(b)
    if options.view_port is not None:
        b.add(ProcessSpec('view', 'iocs_bringup.live', names.VIEW_NODE, parameters={'port': int(options.view_port)},
                          role='view'), publishes=(names.MARKERS_TOPIC,))
    pose_sources = ','.join(sorted(b.publishers.get(names.pose_topic(0), ())))
    for i in range(n):
        spec = ProcessSpec(f'agent_{i}', 'iocs_agent.node', names.AGENT_NODE, names.agent_namespace(i),
                           parameters={'agent_id': i, 'pose_publishers': pose_sources}, role='agent')
        if i in options.remote_agents:
            b.remote.append(spec)
            for topic in (names.state_topic(i), names.cmd_topic(i)):
                b.publishers.setdefault(topic, set()).add(spec.full_name)
        else:
            b.add(spec, publishes=(names.state_topic(i), names.cmd_topic(i)))
    b.record.update({names.GOAL_TOPIC: 'iocs_msgs/msg/FormationGoal', names.SCENARIO_TOPIC: 'std_msgs/msg/String'})
    if scenario.run.mode == 'lockstep':
        b.record[names.CLOCK_TOPIC] = 'rosgraph_msgs/msg/Clock'
    for i in range(n):
        b.record[names.pose_topic(i)] = 'geometry_msgs/msg/PoseStamped'
        b.record[names.state_topic(i)] = 'iocs_msgs/msg/AgentState'
        b.record[names.cmd_topic(i)] = 'geometry_msgs/msg/Twist'
    rig = b.rig(backend.name)
    if not options.record:
        rig = Rig(rig.backend, rig.processes, {}, rig.publishers, rig.truth_topics, rig.camera, rig.remote)
    if rig.participants > LOCALHOST_PARTICIPANT_LIMIT:
        raise RigError(f'this run needs {rig.participants} ROS processes ({n} agents); with LOCALHOST discovery '
                       f'Fast DDS matches at most {LOCALHOST_PARTICIPANT_LIMIT}: use fewer agents')
    return rig


def ros_parameters(rig: Rig, scenario_file: Path, bag_path: Path | None) -> dict[str, Any]:
    """The run's params.yaml: ``scenario_file`` for every node, and each node's own parameters."""
    params: dict[str, Any] = {'/**': {'ros__parameters': {'scenario_file': str(scenario_file)}}}
    for spec in rig.processes:
        own = dict(spec.parameters)
        if spec.role == 'recorder':
            if bag_path is None:
                continue
            own = {'bag_path': str(bag_path), 'topics': [f'{t}={m}' for t, m in rig.record_topics.items()],
                   'flush_period': 0.5}
        if own:
            params[spec.full_name] = {'ros__parameters': own}
    return params
