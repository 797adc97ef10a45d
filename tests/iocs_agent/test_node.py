"""The agent node with real rclpy: what it listens to, and several agents sharing one process."""

import time

import numpy as np
import pytest
from conftest import SCENARIOS, spin_until
from geometry_msgs.msg import PoseStamped, Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message

from iocs_agent import names, qos
from iocs_agent.conversions import formation_to_msg, lost_pose_msg, pose_to_bytes
from iocs_agent.formation import in_box
from iocs_agent.node import AgentNode, PackedAgents
from iocs_agent.scenario import ScenarioError, load_scenario
from iocs_agent.wire import decode_agent_state, decode_twist, encode_agent_state
from iocs_agent.yamlsafe import dump
from iocs_bringup.referee import RefereeNode
from iocs_sim.node import SimNode


def test_agent_subscribes_only_to_itself_its_neighbours_and_the_goal(scenario_path, context):
    node = AgentNode(3, str(scenario_path), context=context)
    try:
        topics = sorted(name for name, _ in node.get_subscriber_names_and_types_by_node('iocs_agent', '/agent_3'))
        assert topics == ['/agent_1/pose', '/agent_1/state', '/agent_2/pose', '/agent_2/state', '/agent_3/pose',
                          '/formation_goal']
        published = sorted(name for name, _ in node.get_publisher_names_and_types_by_node('iocs_agent', '/agent_3'))
        assert '/agent_3/cmd_vel' in published and '/agent_3/state' in published
        assert not any(t.startswith('/agent_0') for t in topics)  # agent 3 does not observe the leader
    finally:
        node.destroy_node()


def test_agents_of_one_process_subscribe_to_a_topic_they_share_once(scenario_path, context):
    """Agents 1-3 in a pack: every topic one of them needs is subscribed once, by a node that needs it."""
    pack = PackedAgents()
    nodes = [AgentNode(i, str(scenario_path), context=context, pack=pack) for i in (1, 2, 3)]
    try:
        own = {}
        for node in nodes:
            topics = {name for name, _ in node.get_subscriber_names_and_types_by_node(
                'iocs_agent', f'/agent_{node.agent_id}')} - {'/formation_goal'}
            allowed = {f'/agent_{j}/{kind}' for j in node.neighbours for kind in ('pose', 'state')}
            assert topics <= allowed | {f'/agent_{node.agent_id}/pose'}, node.agent_id
            own[node.agent_id] = topics
        needed = set().union(*({f'/agent_{j}/pose' for j in [n.agent_id, *n.neighbours]}
                               | {f'/agent_{j}/state' for j in n.neighbours} for n in nodes))
        subscribed = [t for topics in own.values() for t in topics]
        assert sorted(subscribed) == sorted(needed)  # each once: no topic twice
        assert pack.subscriptions == len(needed) < sum(1 + 2 * len(n.neighbours) for n in nodes)
    finally:
        for node in nodes:
            node.destroy_node()


def test_free_running_agents_that_know_their_pack_take_a_packed_neighbours_pose_with_its_own(tmp_path, context):
    """Free-running, a neighbour's poses are queued deeper than the own: without the pack's members a packed
    neighbour's pose topic is subscribed twice, with them once, at the depth of its owner's; and a packed
    neighbour's state topic not at all (its states are handed over in the process)."""
    sc = load_scenario(SCENARIOS / 'paper_static.yaml', ['run.mode=free'])
    path = tmp_path / 'scenario.yaml'
    path.write_text(dump(dict(sc.raw)))
    counts, depths, states = {}, {}, {}
    for members in ((), (1, 2, 3)):
        pack = PackedAgents(members)
        nodes = [AgentNode(i, str(path), context=context, pack=pack) for i in (1, 2, 3)]
        try:
            counts[members] = pack.subscriptions
            states[members] = sorted(sub.topic_name for n in nodes for sub in n.subscriptions
                                     if sub.topic_name.endswith('/state'))
            depths[members] = sorted((sub.topic_name, sub.qos_profile.depth) for n in nodes for sub in n.subscriptions
                                     if sub.topic_name.endswith('/pose'))
        finally:
            for node in nodes:
                node.destroy_node()
    topics = {'/agent_0/pose', '/agent_1/pose', '/agent_2/pose', '/agent_3/pose',
              '/agent_0/state', '/agent_1/state', '/agent_2/state'}
    assert counts == {(): len(topics) + 2, (1, 2, 3): len(topics) - 2}  # agents 1 and 2 are observed in the pack
    assert states == {(): ['/agent_0/state', '/agent_1/state', '/agent_2/state'], (1, 2, 3): ['/agent_0/state']}
    own, deep = 1, 5  # the own pose's depth, a neighbour's
    assert depths[()] == [('/agent_0/pose', deep), ('/agent_1/pose', own), ('/agent_1/pose', deep),
                          ('/agent_2/pose', own), ('/agent_2/pose', deep), ('/agent_3/pose', own)]
    assert depths[(1, 2, 3)] == [('/agent_0/pose', deep), ('/agent_1/pose', own), ('/agent_2/pose', own),
                                 ('/agent_3/pose', own)]  # 0 is not packed


def test_unknown_agent_id_is_a_clear_error(scenario_path, context):
    with pytest.raises(ScenarioError, match='agent_id 7'):
        AgentNode(7, str(scenario_path), context=context)


def test_sim_and_four_agents_in_one_process_converge(scenario_path, context):
    sim = SimNode(str(scenario_path), context=context)
    referee = RefereeNode(str(scenario_path), autostart=True, context=context)
    agents = [AgentNode(i, str(scenario_path), context=context) for i in range(4)]
    executor = SingleThreadedExecutor(context=context)
    for node in [sim, referee, *agents]:
        executor.add_node(node)
    desired = sim.scenario.formation.desired_at(0)
    box = sim.scenario.run.convergence_box
    converged_at = None
    deadline = time.monotonic() + 120
    try:
        while converged_at is None and time.monotonic() < deadline and sim.tick < 400:
            executor.spin_once(timeout_sec=0.05)
            if sim.tick > 0 and in_box(sim.poses[:, :2], desired, box):
                converged_at = sim.tick
    finally:
        for node in [sim, referee, *agents]:
            node.destroy_node()
    assert converged_at is not None and converged_at <= 300
    assert all(a.core.stepped_tick >= converged_at - 1 for a in agents)
    assert np.all(np.isfinite(sim.poses))


def counting(compute, sizes: list[int]):
    """``compute`` of a batch, recording how many members each call served."""
    def counted(offered):
        sizes.append(len(offered))
        return compute(offered)
    return counted


def test_a_lockstep_pack_observes_its_own_poses_of_a_tick_together_and_moves_as_unpacked(scenario_path, context):
    """Lock-step, the four agents of one pack observe their own poses of a tick in one batch (then step
    in one), and the robots move exactly as with four unpacked agents."""
    poses = {}
    batches: list[int] = []
    for packed in (False, True):
        sim = SimNode(str(scenario_path), context=context)
        referee = RefereeNode(str(scenario_path), autostart=True, context=context)
        pack = PackedAgents(list(range(4))) if packed else None
        agents = [AgentNode(i, str(scenario_path), context=context, pack=pack) for i in range(4)]
        if pack is not None:
            pack.observations._compute = counting(pack.observations._compute, batches)
        executor = SingleThreadedExecutor(context=context)
        for node in [sim, referee, *agents]:
            executor.add_node(node)
        try:
            assert spin_until(executor, lambda sim=sim: sim.tick >= 30, seconds=120)
            poses[packed] = sim.poses.copy() if sim.tick == 30 else None
        finally:
            for node in [sim, referee, *agents]:
                node.destroy_node()
    assert batches and set(batches) == {4}  # every tick's four own poses in one observation
    assert len(batches) >= 30
    assert poses[True] is not None and poses[False] is not None
    assert np.array_equal(poses[True], poses[False])


def test_with_the_safety_stage_an_agent_also_hears_its_own_sensing_only(tmp_path, context):
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml', ['control.safety=barrier'])
    path = tmp_path / 'scenario.yaml'
    path.write_text(dump(dict(sc.raw)))
    node = AgentNode(3, str(path), context=context)
    try:
        topics = sorted(name for name, _ in node.get_subscriber_names_and_types_by_node('iocs_agent', '/agent_3'))
        assert topics == ['/agent_1/pose', '/agent_1/state', '/agent_2/pose', '/agent_2/state', '/agent_3/nearby',
                          '/agent_3/pose', '/agent_3/proximity', '/formation_goal']
    finally:
        node.destroy_node()


def test_a_packed_free_running_agent_whose_own_pose_stops_stops_its_robot(tmp_path, context):
    """One watchdog timer for the pack (not one per agent) still stops exactly the robot without poses."""
    sc = load_scenario(SCENARIOS / 'paper_static.yaml', ['run.mode=free'])
    path = tmp_path / 'scenario.yaml'
    path.write_text(dump(dict(sc.raw)))
    pack = PackedAgents()
    agents = [AgentNode(i, str(path), context=context, pack=pack,
                        parameter_overrides=[Parameter('check_publishers', value=False)]) for i in (0, 1, 2)]
    referee = RefereeNode(str(path), autostart=True, context=context)
    source = Node('pose_source', context=context)
    pose_pubs = {i: source.create_publisher(PoseStamped, names.pose_topic(i), qos.publisher_qos('free'))
                 for i in (0, 1, 2)}
    commands: dict[int, list[tuple[float, float]]] = {0: [], 1: [], 2: []}
    for i in commands:
        source.create_subscription(Twist, f'/agent_{i}/cmd_vel',
                                   lambda data, i=i: commands[i].append(decode_twist(data)[::5]),
                                   qos.command_qos('free'), raw=True)
    executor = SingleThreadedExecutor(context=context)
    for node in [*agents, referee, source]:
        executor.add_node(node)
    poses = {i: np.array([0.3 + 0.2 * i, 0.4, 0.1 * i]) for i in (0, 1, 2)}
    clock = source.get_clock()
    dt = sc.control.dt

    def publish_poses(who):
        stamp = clock.now().nanoseconds
        for i in who:
            pose_pubs[i].publish(pose_to_bytes(poses[i], stamp))
        end = clock.now().nanoseconds + int(dt * 1e9)
        while clock.now().nanoseconds < end:
            executor.spin_once(timeout_sec=dt / 4)

    try:
        assert sum(len(list(a.timers)) for a in agents) == 2  # the partial flush and the watchdog, for all three
        assert spin_until(executor, lambda: all(a.core is not None for a in agents) and all(
            p.get_subscription_count() for p in pose_pubs.values()), 120.0)
        for _ in range(3000):  # a hang guard, not a time bound: every agent commands a move first
            publish_poses((0, 1, 2))
            if all(any(c != (0.0, 0.0) for c in commands[i]) for i in (1, 2)):
                break
        assert not agents[2]._stopped
        for _ in range(3000):
            publish_poses((0, 1))  # agent 2's camera view is lost
            if agents[2]._stopped:
                break
        assert agents[2]._stopped
        assert spin_until(executor, lambda: commands[2][-1] == (0.0, 0.0), 120.0)  # the stop reaches the robot
        assert not agents[1]._stopped  # the others go on
    finally:
        executor.shutdown()
        for node in [*agents, referee, source]:
            node.destroy_node()


class FreePair:
    """Free-running agents 0 and 1 (1 observes 0) packed in one process, fed by calling their handlers (the
    timers never run: what is under test is the order, not the wait). ``states``/``commands``: per agent,
    the tick of every state and command published (a stop is a command too); ``sent``: the state bytes."""

    def __init__(self, tmp_path, context, members=()):
        sc = load_scenario(SCENARIOS / 'paper_static.yaml', ['run.mode=free'])
        path = tmp_path / 'scenario.yaml'
        path.write_text(dump(dict(sc.raw)))
        self.pack = PackedAgents(members)
        self.agents = [AgentNode(i, str(path), context=context, pack=self.pack,
                                 parameter_overrides=[Parameter('check_publishers', value=False)]) for i in (0, 1)]
        assert self.agents[1].neighbours == [0]
        self.commands: dict[int, list[int]] = {0: [], 1: []}
        self.states: dict[int, list[int]] = {0: [], 1: []}
        self.sent: dict[int, list[bytes]] = {0: [], 1: []}
        for a in self.agents:  # agent 1 hears 0's state from the pack only (handed over in-process, as DDS would)
            a.state_pub.publish = lambda data, i=a.agent_id: (self.states[i].append(decode_agent_state(data).tick),
                                                              self.sent[i].append(data))
            a.cmd_pub.publish = lambda data, a=a: self.commands[a.agent_id].append(a.core.stepped_tick)
        self.dt_ns = int(sc.control.dt * 1e9)
        self.t0 = self.agents[0].get_clock().now().nanoseconds - 10 * self.dt_ns
        goal = formation_to_msg(sc.formation, sc.control.dt, self.t0)
        for a in self.agents:
            a._on_goal(goal)

    def pose(self, i, tick, lost=False):
        stamp = self.t0 + tick * self.dt_ns
        data = (serialize_message(lost_pose_msg(stamp)) if lost
                else pose_to_bytes(np.array([0.3 + 0.2 * i, 0.4, 0.3]), stamp))
        if i == 0:
            self.agents[1]._on_pose(0, data)
        self.agents[i]._on_pose(i, data)

    def ticks(self, *ticks):
        for tick in ticks:
            self.pose(0, tick)
            self.pose(1, tick)
            assert not self.agents[1]._stopped  # a command of the law: 0's state of the tick was there for the step

    def destroy(self):
        for a in self.agents:
            a.destroy_node()


def test_a_packed_agent_whose_next_own_pose_comes_before_the_others_is_stepped_before_it_observes_again(
        tmp_path, context):
    """The own pose of the next tick while this tick's observation still waits for another member: this tick is
    observed and stepped first (a command of every tick, in order), then the next one is taken; a member's step
    has its packed neighbour's state of the same tick, handed over in-process."""
    pair = FreePair(tmp_path, context)
    try:
        pair.ticks(1, 2)
        assert pair.commands == {0: [1, 2], 1: [1, 2]} and pair.states == {0: [1, 2], 1: [1, 2]}
        pair.pose(0, 3)  # agent 1's pose of tick 3 is late: agent 0's observation waits for it
        assert pair.states[0] == [1, 2]
        pair.pose(0, 4)  # ... still late: agent 0's tick 3 is observed and stepped before tick 4 is taken, and
        # agent 1, which missed tick 3, does not hold tick 4 back (one command per tick, none a stop for 'no new
        # own pose')
        assert pair.states[0] == [1, 2, 3, 4] and pair.commands[0] == [1, 2, 3, 4]
        assert pair.states[1] == [1, 2] and pair.commands[1] == [1, 2]
    finally:
        pair.destroy()


def test_a_packed_neighbour_stores_a_pose_before_its_owner_completes_the_observation_and_steps(tmp_path, context):
    """With the pack's members, 0's pose reaches 0 and 1 through one subscription: 1 must have stored it
    before 0's handler ends the tick's observation (0's pose the last of the tick) and 1's step pairs 0's
    state of the tick with it."""
    pair = FreePair(tmp_path, context, members=(0, 1))
    try:
        subs = {sub.topic_name: sub for a in pair.agents for sub in a.subscriptions}
        core = pair.agents[1].core
        paired = []
        inputs = core.free_running_inputs
        core.free_running_inputs = lambda now, age: (paired.append((core.consistent_pair(0) or (None,))[0]),
                                                     inputs(now, age))[1]
        for tick in (1, 2, 3):
            stamp = pair.t0 + tick * pair.dt_ns
            subs['/agent_1/pose'].callback(pose_to_bytes(np.array([0.5, 0.4, 0.3]), stamp))
            subs['/agent_0/pose'].callback(pose_to_bytes(np.array([0.3, 0.4, 0.3]), stamp))  # ends the batch
        assert paired == [pair.t0 + tick * pair.dt_ns for tick in (1, 2, 3)]
        assert pair.commands == {0: [1, 2, 3], 1: [1, 2, 3]} and not pair.agents[1]._stopped
    finally:
        pair.destroy()


def test_a_waiting_observation_ends_with_the_timer_a_lost_pose_or_a_member_that_leaves(tmp_path, context):
    pair = FreePair(tmp_path, context)
    try:
        pair.ticks(1)
        pair.pose(0, 2)
        assert pair.states[0] == [1] and pair.pack.observations.waiting
        pair.pack._flush_partial()  # the timer: agent 0 is observed and stepped without 1
        assert pair.states[0] == [1, 2] and pair.commands[0] == [1, 2] and not pair.pack.observations.waiting
        assert pair.pack._partial.is_canceled()  # nothing waits: the timer is off
        pair.pose(1, 2)  # agent 1's late pose of tick 2 is observed and stepped alone
        assert pair.states[1] == [1, 2] and pair.commands[1] == [1, 2]
        pair.pose(0, 3)
        assert pair.states[0] == [1, 2] and not pair.pack._partial.is_canceled()  # waits for 1, the timer on
        pair.pose(1, 3, lost=True)  # the camera lost robot 1: 0 waits no longer
        assert pair.states[0] == [1, 2, 3] and pair.commands[0] == [1, 2, 3] and pair.pack._partial.is_canceled()
        pair.pose(0, 4)
        pair.agents[1]._on_stranger('a test')  # agent 1 stops for good: it leaves the batches, 0 goes on
        assert pair.states[0] == [1, 2, 3, 4] and pair.commands[0] == [1, 2, 3, 4]
        assert pair.pack.observations.members == [pair.agents[0]]
    finally:
        pair.destroy()


def test_the_dds_copy_of_a_state_handed_over_in_process_is_dropped_even_when_it_comes_late(tmp_path, context):
    pair = FreePair(tmp_path, context)
    try:
        heard = []
        on_state = pair.agents[1]._on_state
        pair.agents[1]._on_state = lambda agent, data: (heard.append(decode_agent_state(data).tick),
                                                        on_state(agent, data))
        pair.ticks(1, 2, 3)
        assert heard == [1, 2, 3]  # handed over
        (from_dds,) = [sub for sub in pair.agents[1].subscriptions if sub.topic_name == '/agent_0/state']
        for data in pair.sent[0][::-1]:  # the copies, the oldest two ticks late (this process was behind)
            from_dds.callback(bytes(data))
        assert heard == [1, 2, 3]
        newest = decode_agent_state(pair.sent[0][-1])
        other = encode_agent_state(*newest._replace(psi=newest.psi + 0.1))  # a state of tick 3 not handed over
        from_dds.callback(other)
        assert heard == [1, 2, 3, 3]
    finally:
        pair.destroy()


def test_a_lockstep_pack_does_not_wait_for_a_lost_own_pose_and_stops_the_robots_concerned(tmp_path, context):
    """Lock-step agents 0 and 1 (1 observes 0) packed, fed by calling their handlers. The camera loses robot 1
    in tick 2: agent 0's observation and step do not wait for it, and 1 commands a stop. It loses robot 0 in
    tick 3: 0 stops, and so does 1, which does not see its neighbour; 1 still gets the state 0 publishes
    again with tick 3 (from the pack, which does not subscribe to a member's state topic)."""
    pack = PackedAgents((0, 1))
    agents = [AgentNode(i, str(SCENARIOS / 'paper_static.yaml'), context=context, pack=pack,
                        parameter_overrides=[Parameter('check_publishers', value=False)]) for i in (0, 1)]
    assert agents[0].mode == 'lockstep' and agents[1].neighbours == [0]
    commands: dict[int, list[tuple[int, bool]]] = {0: [], 1: []}  # (tick, a stop) of every command
    published: dict[int, list[int]] = {0: [], 1: []}  # the ticks of the states each publishes
    for a in agents:  # agent 1 hears 0's state from the pack only (handed over in-process)
        a.state_pub.publish = lambda data, i=a.agent_id: published[i].append(decode_agent_state(data).tick)
        a.cmd_pub.get_subscription_count = lambda: 1  # the simulator's subscription
        a.cmd_pub.publish = lambda data, i=a.agent_id, a=a: commands[i].append(
            (a.core.stepped_tick, decode_twist(data)[0] == 0.0 and decode_twist(data)[5] == 0.0))
    states_heard: list[int] = []  # the ticks of the states of 0 that 1 takes
    on_state = agents[1]._on_state
    agents[1]._on_state = lambda agent, data: (states_heard.append(decode_agent_state(data).tick),
                                               on_state(agent, data))
    sc = agents[0].scenario
    dt_ns = int(sc.control.dt * 1e9)
    t0 = agents[0].get_clock().now().nanoseconds
    try:
        for a in agents:
            a._on_goal(formation_to_msg(sc.formation, sc.control.dt, t0))

        def pose(i: int, tick: int, lost: bool = False) -> None:
            stamp = t0 + tick * dt_ns
            data = (serialize_message(lost_pose_msg(stamp)) if lost
                    else pose_to_bytes(np.array([0.3 + 0.2 * i, 0.4, 0.3]), stamp))
            if i == 0:
                agents[1]._on_pose(0, data)  # the owner's handler last, as PackedAgents hands a shared topic out
            agents[i]._on_pose(i, data)

        for tick in (0, 1):
            pose(0, tick)
            pose(1, tick)
        assert [t for t, _ in commands[0]] == [t for t, _ in commands[1]] == [0, 1]
        assert commands[0][-1] == commands[1][-1] == (1, False)  # the law's commands
        pose(0, 2)
        assert len(commands[0]) == 2 and pack.observations.waiting  # 0 waits for 1's pose
        pose(1, 2, lost=True)
        assert commands[0][-1] == (2, False) and commands[1][-1] == (2, True)
        assert not pack.observations.waiting and not pack.steps.waiting
        pose(0, 3, lost=True)
        pose(1, 3)
        assert commands[0][-1] == (3, True) and commands[1][-1] == (3, True)
        assert not pack.observations.waiting and not pack.steps.waiting
        assert states_heard == [0, 1, 2, 3]
        assert published[0] == [0, 1, 2, 3]  # the state of tick 3 republished (lost pose) goes out too
        assert agents[1].subscriptions and not [s for s in agents[1].subscriptions if s.topic_name.endswith('/state')]
    finally:
        for a in agents:
            a.destroy_node()


def test_a_pack_refuses_a_node_that_is_not_a_member_and_names_a_member_without_a_node(tmp_path, context, capfd):
    """The pack does not subscribe to its members' state topics: a member without a node would leave the
    members observing it without states (said at the first observation), and a node that is no member
    would get its own states twice (refused when it is made)."""
    pack = PackedAgents((0, 1))
    with pytest.raises(ValueError, match=r'agent 2 is not one of the members of its pack \(0, 1\)'):
        AgentNode(2, str(SCENARIOS / 'paper_static.yaml'), context=context, pack=pack,
                  parameter_overrides=[Parameter('check_publishers', value=False)])
    leader = AgentNode(0, str(SCENARIOS / 'paper_static.yaml'), context=context, pack=pack,
                       parameter_overrides=[Parameter('check_publishers', value=False)])
    try:
        assert '/agent_0/pose' in {sub.topic_name for sub in leader.subscriptions}  # the refused node took nothing
        with pytest.raises(ValueError, match='agent 0 has a node in this pack already'):
            AgentNode(0, str(SCENARIOS / 'paper_static.yaml'), context=context, pack=pack)
        leader.state_pub.publish = lambda data: None
        leader.cmd_pub.get_subscription_count = lambda: 1
        leader.cmd_pub.publish = lambda data: None
        sc = leader.scenario
        t0 = leader.get_clock().now().nanoseconds
        leader._on_goal(formation_to_msg(sc.formation, sc.control.dt, t0))
        capfd.readouterr()
        for tick in (0, 1):
            leader._on_pose(0, pose_to_bytes(np.array([0.3, 0.4, 0.3]), t0 + tick * int(sc.control.dt * 1e9)))
        said = capfd.readouterr().err
        assert said.count('pack members without a node in this process: 1;') == 1, said
    finally:
        leader.destroy_node()
