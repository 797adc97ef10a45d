"""Reading iocs bags, complete or cut short, into arrays by tick.

A complete bag (``metadata.yaml`` present) is read with rosbags' AnyReader. A bag whose recorder
was killed has no metadata and no MCAP summary: its complete chunks are read with the ``mcap``
package's stream reader, and :attr:`BagContents.note` says what was recovered.

Arrays are sized by what was really recorded, never by a stamp's value: a message whose stamp (or
tick) lies more than ``OUTLIER_MARGIN_S`` beyond the last tick the recording reached is dropped and
counted (:attr:`RunData.dropped`, :attr:`RunData.notes`). The last tick reached is the number of
ticks published in a lock-step bag (one ``/clock`` and one pose per agent each tick) and the tick of
the newest receive time in a free-running one (stamps and receive times are both wall time there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from iocs_agent.conversions import msg_to_formation, stamp_to_ns
from iocs_agent.formation import Formation
from iocs_agent.geometry import quaternion_to_yaw
from iocs_agent.names import (
    CLOCK_TOPIC,
    GOAL_TOPIC,
    SCENARIO_TOPIC,
    parse_agent_topic,
    parse_truth_topic,
    pose_topic,
)
from iocs_agent.runtime import tick_of_stamp
from iocs_agent.scenario import Scenario, ScenarioError, scenario_from_yaml
from iocs_bringup.bag import BagError, iocs_typestore

FloatArray = NDArray[np.float64]

OUTLIER_MARGIN_S = 1.0  # s: how far beyond the recording's last tick a stamp may lie and still count


@dataclass(frozen=True)
class TopicQos:
    """What a topic's publishers offered, as recorded."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10


@dataclass
class BagContents:
    """Every message of a bag in receive order, with its type and the offered QoS per topic."""

    path: Path
    complete: bool
    topics: dict[str, str]  # topic -> type
    qos: dict[str, TopicQos]
    messages: list[tuple[str, int, bytes]]  # (topic, receive time ns, CDR bytes)
    note: str = ''


def _mcap_file(path: Path) -> Path:
    if path.is_file():
        return path
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path}: no .mcap file (only MCAP bags are supported)')
    return files[0]


def _qos_from_yaml(text: str) -> TopicQos:
    try:
        profiles = yaml.safe_load(text) or []
    except yaml.YAMLError:
        return TopicQos()
    if not profiles:
        return TopicQos()
    first = profiles[0]
    return TopicQos(reliable=first.get('reliability') in (1, 'reliable'),
                    transient_local=first.get('durability') in (1, 'transient_local'),
                    depth=int(first.get('depth', 10) or 10))


def read_bag(path: str | Path) -> BagContents:
    """Read a bag directory (or its .mcap file). Raises BagError if nothing is readable."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    folder = path if path.is_dir() else path.parent
    if (folder / 'metadata.yaml').is_file():
        return _read_complete(folder)
    return _recover(_mcap_file(path))


def _read_complete(folder: Path) -> BagContents:
    from rosbags.highlevel import AnyReader

    messages = []
    with AnyReader([folder]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        qos = {}
        for c in reader.connections:
            profiles = c.ext.offered_qos_profiles
            if profiles:
                p = profiles[0]
                qos[c.topic] = TopicQos(p.reliability.name == 'RELIABLE', p.durability.name == 'TRANSIENT_LOCAL',
                                        int(p.depth) or 10)
            else:
                qos[c.topic] = TopicQos()
        for conn, t, raw in reader.messages():
            messages.append((conn.topic, int(t), bytes(raw)))
    return BagContents(folder, True, topics, qos, messages)


def _recover(mcap: Path) -> BagContents:
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    topics: dict[str, str] = {}
    qos: dict[str, TopicQos] = {}
    messages = []
    error = ''
    with mcap.open('rb') as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    msgtype = schemas.get(record.schema_id, '')
                    channels[record.id] = (record.topic, msgtype)
                    topics[record.topic] = msgtype
                    qos[record.topic] = _qos_from_yaml(record.metadata.get('offered_qos_profiles', ''))
                elif isinstance(record, Message) and record.channel_id in channels:
                    messages.append((channels[record.channel_id][0], int(record.log_time), bytes(record.data)))
        except Exception as exc:  # the cut-off tail of a killed recorder
            error = f'{type(exc).__name__}: {exc}'
    if not messages and not topics:
        raise BagError(f'{mcap}: nothing readable ({error or "empty"})')
    messages.sort(key=lambda m: m[1])
    span = (messages[-1][1] - messages[0][1]) / 1e9 if messages else 0.0
    note = (f'incomplete bag (no metadata.yaml: the recorder did not close it): recovered {len(messages)} messages '
            f'covering {span:.1f} s from complete chunks; messages after the last complete chunk are lost'
            + (f' (stream ended with {error})' if error else ''))
    return BagContents(mcap.parent, False, topics, qos, messages, note)


@dataclass
class RunData:
    """A recorded run as arrays by tick (SI; NaN where nothing was recorded).

    Attributes:
        poses: (T, N, 3) world frame, headings unwrapped over time.
        pose_receive_ns: (T, N) receive time at the recorder, -1 if missing.
        estimates: (T, N, 2) p_hat; psi: (T, N); intermediate: (T, N, 2) r in the body frame;
        held: (T, N, 2) s in the body frame.
        commands: (T, N, 2) (v, omega) computed at tick k (matched by arrival order).
        command_receive_ns: (T, N) receive time of that command, -1 if missing.
        truth: (T, N, 3) the simulator's true poses (``/sim/truth/agent_<i>/pose``, runs through
            the rendered camera), headings wrapped; None when not recorded.
        dropped: messages left out because their tick lay beyond the recording (``pose``,
            ``state``, ``truth``); notes: what the reader left out, in words.
    """

    contents: BagContents
    scenario: Scenario | None
    formation: Formation
    dt: float
    goal_stamp_ns: int
    poses: FloatArray
    pose_receive_ns: NDArray[np.int64]
    estimates: FloatArray
    psi: FloatArray
    intermediate: FloatArray
    held: FloatArray
    commands: FloatArray
    command_receive_ns: NDArray[np.int64]
    pose_stamp_ns: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int64))
    truth: FloatArray | None = None
    dropped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def num_agents(self) -> int:
        return self.formation.num_agents

    @property
    def num_ticks(self) -> int:
        return self.poses.shape[0]


def extract_run(contents: BagContents) -> RunData:
    """Arrange a bag's messages by tick. Raises BagError without a formation goal or poses."""
    store = iocs_typestore()
    scenario = None
    goal = None
    for topic, _, data in contents.messages:
        if topic == SCENARIO_TOPIC and scenario is None:
            text = store.deserialize_cdr(data, 'std_msgs/msg/String').data
            try:
                scenario = scenario_from_yaml(text, source=f'{contents.path} (recorded scenario)')
            except ScenarioError:
                scenario = None
        elif topic == GOAL_TOPIC and goal is None:
            goal = store.deserialize_cdr(data, 'iocs_msgs/msg/FormationGoal')
    if goal is None:
        raise BagError(f'{contents.path}: no /formation_goal: not a bag of an iocs run, or cut before the start')
    try:
        formation = msg_to_formation(goal)  # rosbags messages have the fields rclpy's have
    except ValueError as exc:
        raise BagError(f'{contents.path}: invalid /formation_goal: {exc}') from None
    dt = float(goal.dt)
    t0 = stamp_to_ns(goal.header.stamp)
    n = formation.num_agents

    def tick_of(stamp: Any) -> int:
        return tick_of_stamp(stamp_to_ns(stamp), t0, dt)

    lockstep = CLOCK_TOPIC in contents.topics or (scenario is not None and scenario.run.mode == 'lockstep')
    reached = last_tick_reached(contents, n, t0, dt, lockstep)
    limit = reached + int(math.ceil(OUTLIER_MARGIN_S / dt))
    beyond: dict[str, list[int]] = {'pose': [], 'state': [], 'truth': []}  # ticks of dropped messages

    poses: dict[tuple[int, int], tuple[FloatArray, int, int]] = {}
    states: dict[tuple[int, int], Any] = {}
    commands: dict[int, list[tuple[int, FloatArray]]] = {i: [] for i in range(n)}
    truth: dict[tuple[int, int], FloatArray] = {}
    for topic, t, data in contents.messages:
        agent = parse_truth_topic(topic)
        if agent is not None:
            if agent < n:
                m = store.deserialize_cdr(data, 'geometry_msgs/msg/PoseStamped')
                q = m.pose.orientation
                k = tick_of(m.header.stamp)
                if k > limit:
                    beyond['truth'].append(k)
                elif k >= 0:
                    truth[(k, agent)] = np.array(
                        [m.pose.position.x, m.pose.position.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)])
            continue
        parsed = parse_agent_topic(topic)
        if parsed is None or parsed[0] >= n:
            continue
        agent, kind = parsed
        if kind == 'pose':
            m = store.deserialize_cdr(data, 'geometry_msgs/msg/PoseStamped')
            q = m.pose.orientation
            k = tick_of(m.header.stamp)
            stamp = stamp_to_ns(m.header.stamp)
            if k > limit:
                beyond['pose'].append(k)
            elif k >= 0:
                poses[(k, agent)] = (np.array([m.pose.position.x, m.pose.position.y,
                                               quaternion_to_yaw(q.x, q.y, q.z, q.w)]), t, stamp)
        elif kind == 'state':
            m = store.deserialize_cdr(data, 'iocs_msgs/msg/AgentState')
            if int(m.tick) > limit:
                beyond['state'].append(int(m.tick))
            else:
                states[(int(m.tick), agent)] = m
        elif kind == 'cmd_vel':
            m = store.deserialize_cdr(data, 'geometry_msgs/msg/Twist')
            commands[agent].append((t, np.array([m.linear.x, m.angular.z])))
    if not poses:
        raise BagError(f'{contents.path}: no poses recorded')
    ticks = max(k for k, _ in poses) + 1
    pose_arr = np.full((ticks, n, 3), np.nan)
    recv = np.full((ticks, n), -1, dtype=np.int64)
    stamps = np.full((ticks, n), -1, dtype=np.int64)
    for (k, i), (p, t, stamp) in poses.items():
        pose_arr[k, i], recv[k, i], stamps[k, i] = p, t, stamp
    for i in range(n):  # unwrap headings over time for plotting and turning
        ok = np.isfinite(pose_arr[:, i, 2])
        pose_arr[ok, i, 2] = np.unwrap(pose_arr[ok, i, 2])
    est = np.full((ticks, n, 2), np.nan)
    psi = np.full((ticks, n), np.nan)
    inter = np.full((ticks, n, 2), np.nan)
    held = np.full((ticks, n, 2), np.nan)
    for (k, i), m in states.items():
        if 0 <= k < ticks:
            est[k, i] = (m.position_estimate.x, m.position_estimate.y)
            psi[k, i] = m.psi
            inter[k, i] = (m.intermediate_point.x, m.intermediate_point.y)
            held[k, i] = (m.held_target.x, m.held_target.y)
    cmd = np.full((ticks, n, 2), np.nan)
    cmd_recv = np.full((ticks, n), -1, dtype=np.int64)
    for i in range(n):
        if lockstep:
            # Exactly one command per tick, in order: the j-th command is the one of tick j.
            for k, (t, value) in enumerate(commands[i][:ticks]):
                cmd[k, i], cmd_recv[k, i] = value, t
            continue
        # Free-running: a command belongs to the newest pose of its agent that arrived before it.
        arrivals = recv[:, i]
        known = np.flatnonzero(arrivals >= 0)
        for t, value in commands[i]:
            j = np.searchsorted(arrivals[known], t, side='right') - 1
            if j >= 0:
                k = known[j]
                if cmd_recv[k, i] < 0:
                    cmd[k, i], cmd_recv[k, i] = value, t
    truth_arr = None
    if truth:
        truth_arr = np.full((ticks, n, 3), np.nan)
        for (k, i), p in truth.items():
            if 0 <= k < ticks:
                truth_arr[k, i] = p
    dropped = {kind: len(ks) for kind, ks in beyond.items() if ks}
    notes = [_dropped_note(beyond, reached, limit - reached, dt)] if dropped else []
    return RunData(contents, scenario, formation, dt, t0, pose_arr, recv, est, psi, inter, held, cmd, cmd_recv,
                   stamps, truth_arr, dropped, notes)


def last_tick_reached(contents: BagContents, num_agents: int, goal_stamp_ns: int, dt: float, lockstep: bool) -> int:
    """The last tick the recording really reached, from what was recorded rather than from any stamp.

    Lock-step: the simulator publishes one ``/clock`` and one pose per agent each tick from tick 0,
    so the number of those messages bounds the ticks. Free-running: stamps are wall time, like the
    recorder's receive times, so the newest receive time bounds them.
    """
    if lockstep:
        counts: dict[str, int] = {}
        for topic, _, _ in contents.messages:
            counts[topic] = counts.get(topic, 0) + 1
        published = counts.get(CLOCK_TOPIC, 0) or max(counts.get(pose_topic(i), 0) for i in range(num_agents))
        return published - 1
    newest = max((t for _, t, _ in contents.messages), default=goal_stamp_ns)
    return tick_of_stamp(newest, goal_stamp_ns, dt)


def _dropped_note(beyond: dict[str, list[int]], reached: int, margin: int, dt: float) -> str:
    what = ', '.join(f'{len(ks)} {kind} message{"s" if len(ks) > 1 else ""}' for kind, ks in beyond.items() if ks)
    furthest = max(max(ks) for ks in beyond.values() if ks)
    return (f'dropped {what} whose tick lies beyond the recording (after tick {reached + margin}: the last '
            f'tick recorded, {reached}, plus {margin * dt:.1f} s); the furthest was {(furthest - reached) * dt:.1f} s '
            'after the end of the recording')
