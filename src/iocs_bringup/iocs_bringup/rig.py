"""What a run starts, as data: the processes of each backend, their parameters and what is recorded.

A *backend* says what stands in for the camera and the robots (see :data:`BACKENDS`):

==================  =======================================================================
``sim``             the kinematic simulator publishes ideal poses (the paper's setting)
``sim+camera``      the simulator's true poses -> rendered camera -> vision node -> agents
``emulated``        e-puck emulators on ptys (their own ideal camera) + one bridge per robot
``emulated+camera`` the emulators' true poses -> rendered camera -> vision node -> agents ->
                    bridges -> ptys: the whole hardware path, emulated
``epuck``           real e-pucks (hardware file) + the vision node on a real camera
==================  =======================================================================

:func:`rig_for` turns a scenario and a backend into a :class:`Rig`: one :class:`ProcessSpec` per
process (module, node name, namespace, ROS parameters), the topics to record, which node must
publish each safety-relevant topic, and which pose topics tell the truth. It is pure (no ROS, no
processes): the orchestrator starts what it says, and the rig is unit-tested without a graph.
Adding a backend is one entry in :data:`BACKENDS` and, if it needs new processes, one builder.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from iocs_agent import names
from iocs_agent.names import full_node_name
from iocs_agent.safety import SafetyKind
from iocs_agent.scenario import SHIPPED_CONFIG, Scenario

# LOCALHOST discovery of the Fast DDS in the wheels matches at most this many participants.
LOCALHOST_PARTICIPANT_LIMIT = 32
# How a run's participants find each other (RigOptions.discovery, ``iocs run --discovery``):
# ``simple``: Fast DDS's own (ROS_AUTOMATIC_DISCOVERY_RANGE), with LOCALHOST at most LOCALHOST_PARTICIPANT_LIMIT;
# ``server``: a Fast DDS discovery server of the run (iocs_bringup.discovery), on the loopback, or on the
#     run's ``--interface`` (where other machines' ``iocs host --discovery ADDRESS:PORT`` reach it);
# ``auto``: ``server`` when the run has more participants than LOCALHOST ``simple`` matches, else ``simple``.
# ``iocs run --discovery ADDRESS:PORT`` names someone else's server instead (multi-host runs, docs/network.md).
DISCOVERY_MODES = ('auto', 'simple', 'server')


def config_dir() -> Path:
    """``$IOCS_CONFIG_DIR``, else the repository's ``config/`` (:data:`iocs_agent.scenario.SHIPPED_CONFIG`)."""
    env = os.environ.get('IOCS_CONFIG_DIR')
    return Path(env) if env else SHIPPED_CONFIG


class RigError(ValueError):
    """A backend or option that cannot be put together (unknown backend, missing camera file...)."""


@dataclass(frozen=True)
class NodeSpec:
    """One ROS node of a process: its name, namespace and ROS parameters."""

    node: str
    namespace: str = '/'
    parameters: Mapping[str, Any] = field(default_factory=dict)

    @property
    def full_name(self) -> str:
        return full_node_name(self.node, self.namespace)


@dataclass(frozen=True)
class ProcessSpec:
    """One child process of a run, running one ROS node (or several: ``more_nodes``).

    Attributes:
        name: the process's name in logs and messages (``sim``, ``agent_2``, ``bridge_0``...).
        module: the Python module run as ``python -m module``.
        node: the node's name (``iocs_agent.names``).
        namespace: the node's namespace (``/agent_<i>`` for per-agent nodes).
        parameters: the node's ROS parameters (written to the run's params.yaml).
        start_after: paths that must exist before the process is started (e.g. an emulated robot's pty).
        role: what the process is for: ``agent``, ``pose_source``, ``referee``, ``recorder``, ``bridge``,
            ``camera``, ``vision``, ``sensing`` (nearby robots from a pose source of your own) or ``view``.
        device: the robot device a bridge drives (for the dead-man stop when the bridge dies).
        more_nodes: further nodes of the same process (packed agents, :mod:`iocs_agent.pack`); a
            process with several nodes gets no ``__ns`` remapping (each node has its namespace).
        args: the module's own arguments, before ``--ros-args`` (e.g. ``--agents 0,1``).
    """

    name: str
    module: str
    node: str
    namespace: str = '/'
    parameters: Mapping[str, Any] = field(default_factory=dict)
    start_after: tuple[Path, ...] = ()
    role: str = ''
    device: str = ''
    more_nodes: tuple[NodeSpec, ...] = ()
    args: tuple[str, ...] = ()

    @property
    def full_name(self) -> str:
        """The (first) node's fully qualified name (``/agent_0/iocs_agent``, ``/iocs_sim``)."""
        return full_node_name(self.node, self.namespace)

    @property
    def nodes(self) -> tuple[NodeSpec, ...]:
        """Every node of the process, the first one first."""
        return (NodeSpec(self.node, self.namespace, self.parameters), *self.more_nodes)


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
        truth_array: the topic carrying the same true poses of a tick in one PoseArray (the simulator's
            ``/sim/poses``), which the monitor then takes instead of ``truth_topics``; empty: none.
        camera: a vision node measures the poses (progress hints name the camera when poses stop).
        remote: nodes of the run that another machine starts (``iocs host``): waited for, not started.
        discovery: ``simple``, ``server`` (the run starts a discovery server) or ``external`` (someone
            else's server, ``ADDRESS:PORT``); see DISCOVERY_MODES.
    """

    backend: str
    processes: tuple[ProcessSpec, ...]
    record_topics: dict[str, str]
    publishers: dict[str, frozenset[str]]
    truth_topics: tuple[str, ...]
    truth_array: str = ''
    camera: bool = False
    remote: tuple[ProcessSpec, ...] = ()
    discovery: str = 'simple'

    def expected_nodes(self) -> set[tuple[str, str]]:
        """(node, namespace) of every node the run waits for, started here (packed ones too) or on another machine."""
        return {(n.node, n.namespace) for p in (*self.processes, *self.remote) for n in p.nodes}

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
        emulated_generation: the e-puck generation the ``emulated`` backends emulate (``epuck1``/``epuck2``).
        pack: agents per agent process (1: one process each; K: ``iocs_agent.pack`` processes of K); remote
            agents are never packed here (their host starts them).
        discovery: one of DISCOVERY_MODES, or ``ADDRESS:PORT`` of a discovery server the run uses.
        discovery_range: the run's effective ``ROS_AUTOMATIC_DISCOVERY_RANGE``: only LOCALHOST is limited to
            LOCALHOST_PARTICIPANT_LIMIT participants (``auto`` then starts a server).
    """

    run_dir: Path
    record: bool = True
    seed: int | None = None
    view_port: int | None = None
    camera: Any = None
    hardware: Any = None
    remote_agents: tuple[int, ...] = ()
    emulated_generation: str = 'epuck1'
    pack: int = 1
    discovery: str = 'auto'
    discovery_range: str = 'LOCALHOST'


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
        self.truth_array = ''
        self.camera = False
        self.remote: list[ProcessSpec] = []

    def add(self, spec: ProcessSpec, publishes: tuple[str, ...] = ()) -> ProcessSpec:
        self.processes.append(spec)
        for topic in publishes:
            self.publishers.setdefault(topic, set()).add(spec.full_name)
        return spec

    def add_packed(self, spec: ProcessSpec, publishes: Mapping[str, tuple[str, ...]]) -> ProcessSpec:
        """A process of several nodes; ``publishes``: full node name -> the topics it publishes."""
        self.processes.append(spec)
        for node, topics in publishes.items():
            for topic in topics:
                self.publishers.setdefault(topic, set()).add(node)
        return spec

    def seed_parameters(self) -> dict[str, Any]:
        return {} if self.options.seed is None else {'seed': int(self.options.seed)}

    def rig(self, backend: str) -> Rig:
        return Rig(backend, tuple(self.processes), dict(self.record),
                   {t: frozenset(p) for t, p in self.publishers.items()}, tuple(self.truth), self.truth_array,
                   self.camera, tuple(self.remote))


def _pose_topics(n: int) -> tuple[str, ...]:
    """What the agents' pose source publishes: poses and (with the safety stage) the nearby robots."""
    return (*(names.pose_topic(i) for i in range(n)), *(names.nearby_topic(i) for i in range(n)))


def _build_sim(b: _Builder) -> None:
    b.add(ProcessSpec('sim', 'iocs_sim.node', names.SIM_NODE, parameters=b.seed_parameters(), role='pose_source'),
          publishes=(*_pose_topics(b.n), names.TRUTH_ARRAY_TOPIC, names.CLOCK_TOPIC))
    b.truth_array = names.TRUTH_ARRAY_TOPIC


def _build_sim_camera(b: _Builder) -> None:
    truth = tuple(names.truth_topic(i) for i in range(b.n))
    b.add(ProcessSpec('sim', 'iocs_sim.node', names.SIM_NODE,
                      parameters={**b.seed_parameters(), 'pose_prefix': names.TRUTH_PREFIX}, role='pose_source'),
          publishes=(*truth, names.TRUTH_ARRAY_TOPIC, names.CLOCK_TOPIC))
    _add_rendered_camera(b)
    b.truth_array = names.TRUTH_ARRAY_TOPIC


def _add_rendered_camera(b: _Builder) -> None:
    """A rendered camera of the true poses, and the vision node that measures them for the agents."""
    truth = tuple(names.truth_topic(i) for i in range(b.n))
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
              publishes=(names.odom_topic(i), names.proximity_topic(i)))
        b.record[names.odom_topic(i)] = 'nav_msgs/msg/Odometry'
        b.record[names.proximity_topic(i)] = 'geometry_msgs/msg/PoseArray'


def _build_emulated(b: _Builder, camera: bool = False) -> None:
    from epuck_bridge.emulated import device_link

    devices_dir = (b.options.run_dir / 'devices').resolve()
    generation = b.options.emulated_generation
    parameters = {'devices_dir': str(devices_dir), 'generation': generation, **b.seed_parameters()}
    if camera:
        parameters['pose_prefix'] = names.TRUTH_PREFIX
    b.add(ProcessSpec('robots', 'epuck_bridge.emulated', names.EMULATED_ROBOTS_NODE, parameters=parameters,
                      role='pose_source'),
          publishes=tuple(names.truth_topic(i) for i in range(b.n)) if camera else _pose_topics(b.n))
    if camera:
        _add_rendered_camera(b)
    _add_bridges(b, {i: str(device_link(devices_dir, i)) for i in range(b.n)},
                 {'command_rate': 50.0, 'generation': generation}, True)


def _build_epuck(b: _Builder) -> None:
    hw = b.options.hardware
    if hw is None:
        raise RigError('the epuck backend needs a hardware file (the robots and their devices)')
    devices = {r.agent: r.device for r in hw.robots}
    _add_bridges(b, devices, {'command_rate': hw.command_rate, 'watchdog': hw.watchdog, 'generation': hw.generation},
                 False)
    if b.options.camera is not None:
        _add_vision(b)
        return
    b.publishers.update({names.pose_topic(i): set() for i in range(b.n)})  # someone else's camera: not checked
    if b.scenario.safety.kind is not SafetyKind.NONE:  # it publishes only poses: sensing from them here
        b.add(ProcessSpec('sensing', 'iocs_agent.nearby', names.SENSING_NODE, role='sensing'),
              publishes=tuple(names.nearby_topic(i) for i in range(b.n)))


BACKENDS: dict[str, Backend] = {
    'sim': Backend('sim', 'the kinematic simulator publishes ideal poses', (), '', _build_sim),
    'sim+camera': Backend('sim+camera', 'simulator -> rendered camera -> vision node -> agents (lock-step or '
                          'free-running, as the scenario says)', ('run.sim_collisions=true',), 'rendered.yaml',
                          _build_sim_camera, needs_camera=True),
    'emulated': Backend('emulated', 'e-puck emulators on ptys and one bridge per robot (free-running)',
                        ('run.mode=free',), '', _build_emulated),
    'emulated+camera': Backend('emulated+camera', 'e-puck emulators -> rendered camera -> vision node -> agents -> '
                               'bridges -> ptys (free-running)', ('run.mode=free',), 'rendered.yaml',
                               lambda b: _build_emulated(b, camera=True), needs_camera=True),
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
    _add_agents(b, pose_sources, options.pack, frozenset(options.remote_agents))
    b.record.update({names.GOAL_TOPIC: 'iocs_msgs/msg/FormationGoal', names.SCENARIO_TOPIC: 'std_msgs/msg/String'})
    if scenario.run.mode == 'lockstep':
        b.record[names.CLOCK_TOPIC] = 'rosgraph_msgs/msg/Clock'
    for i in range(n):
        b.record[names.pose_topic(i)] = 'geometry_msgs/msg/PoseStamped'
        b.record[names.state_topic(i)] = 'iocs_msgs/msg/AgentState'
        b.record[names.cmd_topic(i)] = 'geometry_msgs/msg/Twist'
        if scenario.safety.kind is not SafetyKind.NONE:
            b.record[names.nearby_topic(i)] = 'geometry_msgs/msg/PoseArray'
    rig = b.rig(backend.name)
    if not options.record:
        rig = replace(rig, record_topics={})
    return replace(rig, discovery=discovery_for(rig.participants, options.discovery, options.discovery_range))


def _add_agents(b: _Builder, pose_sources: str, pack: int, remote: frozenset[int] = frozenset()) -> None:
    """One process per agent (``pack`` 1), or processes of ``pack`` agents each (the last one may hold fewer).

    A ``remote`` agent is started by another machine (``iocs host``): its spec goes to the rig's remote
    nodes (waited for, not started), its node is still the only allowed publisher of its state and command.
    Packing applies to the local agents only.
    """
    if pack < 1:
        raise RigError(f'pack must be at least 1 agent per process, got {pack}')

    def agent(i: int) -> NodeSpec:
        return NodeSpec(names.AGENT_NODE, names.agent_namespace(i), {'agent_id': i, 'pose_publishers': pose_sources})

    def publishes(i: int) -> tuple[str, ...]:
        return (names.state_topic(i), names.cmd_topic(i))

    def single(i: int) -> ProcessSpec:
        a = agent(i)
        return ProcessSpec(f'agent_{i}', 'iocs_agent.node', a.node, a.namespace, parameters=a.parameters, role='agent')

    local = [i for i in range(b.n) if i not in remote]
    for i in sorted(remote):
        spec = single(i)
        b.remote.append(spec)
        for topic in publishes(i):
            b.publishers.setdefault(topic, set()).add(spec.full_name)
    if pack == 1:
        for i in local:
            b.add(single(i), publishes=publishes(i))
        return
    from iocs_agent.pack import format_agents

    for first in range(0, len(local), pack):
        ids = local[first:first + pack]
        nodes = [agent(i) for i in ids]
        contiguous = ids == list(range(ids[0], ids[-1] + 1))
        name = f'agents_{ids[0]}' if len(ids) == 1 else (f'agents_{ids[0]}-{ids[-1]}' if contiguous
                                                          else 'agents_' + '_'.join(map(str, ids)))
        b.add_packed(ProcessSpec(name, 'iocs_agent.pack', nodes[0].node, nodes[0].namespace,
                                 parameters=nodes[0].parameters, role='agent', more_nodes=tuple(nodes[1:]),
                                 args=('--agents', format_agents(ids))),
                     {a.full_name: publishes(i) for i, a in zip(ids, nodes, strict=True)})


def is_server_address(text: str) -> bool:
    """Whether ``text`` is ``ADDRESS:PORT`` (a discovery server of someone else's, ``--discovery ADDRESS:PORT``)."""
    address, sep, port = text.rpartition(':')
    return bool(sep and address and port.isdigit() and 0 < int(port) < 65536)


def discovery_for(participants: int, mode: str, discovery_range: str = 'LOCALHOST') -> str:
    """``simple``, ``server`` or ``external`` for a run of ``participants`` DDS participants (see DISCOVERY_MODES).

    ``mode`` is one of DISCOVERY_MODES or ``ADDRESS:PORT`` (``external``: the run's processes are clients of
    that server). Only LOCALHOST simple discovery is limited to LOCALHOST_PARTICIPANT_LIMIT participants
    (multicast on an interface or a subnet is not): ``auto`` is ``server`` only then.

    Raises:
        RigError: an unknown mode, or ``simple`` for more participants than LOCALHOST discovery matches.
    """
    if is_server_address(mode):
        return 'external'
    if mode not in DISCOVERY_MODES:
        raise RigError(f'discovery must be one of {", ".join(DISCOVERY_MODES)} or ADDRESS:PORT of a discovery '
                       f'server, got {mode!r}')
    limited = discovery_range == 'LOCALHOST' and participants > LOCALHOST_PARTICIPANT_LIMIT
    if mode == 'auto':
        return 'server' if limited else 'simple'
    if mode == 'simple' and limited:
        raise RigError(f'this run needs {participants} ROS processes; with LOCALHOST discovery Fast DDS matches at '
                       f'most {LOCALHOST_PARTICIPANT_LIMIT}: pack agents (--pack K), or let the run start a '
                       'discovery server (--discovery auto or server)')
    return mode


def ros_parameters(rig: Rig, scenario_file: Path, bag_path: Path | None) -> dict[str, Any]:
    """The run's params.yaml: ``scenario_file`` for every node, and each node's own parameters."""
    params: dict[str, Any] = {'/**': {'ros__parameters': {'scenario_file': str(scenario_file)}}}
    for spec in rig.processes:
        for node in spec.nodes:
            own = dict(node.parameters)
            if spec.role == 'recorder':
                if bag_path is None:
                    continue
                own = {'bag_path': str(bag_path), 'topics': [f'{t}={m}' for t, m in rig.record_topics.items()],
                       'flush_period': 0.5}
            if own:
                params[node.full_name] = {'ros__parameters': own}
    return params
