import math
from collections.abc import Callable

import numpy as np
import pytest
from conftest import SCENARIOS

from iocs_agent.kinematics import integrate_unicycle
from iocs_agent.law import ControlParams, Strategy
from iocs_agent.runtime import (
    HISTORY,
    AgentCore,
    CommandOut,
    InputBounds,
    InputError,
    NeighbourPolicy,
    ObserveBatch,
    PairHistory,
    StepBatch,
    observe_together,
    step_together,
)
from iocs_agent.safety import SafetyParams
from iocs_agent.scenario import Arena

DT_NS = 20_000_000
PARAMS = ControlParams()
ARENA = InputBounds.around(1.6, 1.2, 0.5)


def core(agent=2, neighbours=(1, 0), lockstep=True, bounds=ARENA):
    return AgentCore(agent, list(neighbours), PARAMS, [(0, np.array([0.5, 0.6])), (300, np.array([0.1, 0.1]))], 0,
                     lockstep=lockstep, bounds=bounds)


def feed_tick(c, tick, own=True, poses=(1, 0), states=(1, 0)):
    out = None
    now = tick * DT_NS
    if own:
        out = c.on_pose(c.agent_id, tick * DT_NS, np.array([0.3, 0.4, 0.1]), now_ns=now)
    for j in poses:
        c.on_pose(j, tick * DT_NS, np.array([0.1 * j, 0.2, 0.0]), now_ns=now)
    for j in states:
        c.on_state(j, tick, np.array([0.1 * j, 0.2]), 0.0, now_ns=now)
    return out


def test_lockstep_command_waits_for_every_input_of_the_tick():
    c = core()
    out = c.on_pose(2, 0, np.array([0.3, 0.4, 0.1]))
    assert out is not None and out.tick == 0
    assert c.lockstep_command() is None
    c.on_pose(1, 0, np.array([0.1, 0.2, 0.0]))
    c.on_pose(0, 0, np.array([0.0, 0.2, 0.0]))
    c.on_state(1, 0, np.array([0.1, 0.2]), 0.0)
    assert c.lockstep_command() is None  # agent 0's state of tick 0 is missing
    c.on_state(0, 1, np.array([0.0, 0.2]), 0.0)  # a later tick does not count
    assert c.lockstep_command() is None
    c.on_state(0, 0, np.array([0.0, 0.2]), 0.0)
    command = c.lockstep_command()
    assert command is not None and command.tick == 0
    assert c.lockstep_command() is None  # once per tick


def test_inputs_may_arrive_before_the_own_pose():
    c = core()
    feed_tick(c, 0, own=False)
    assert c.lockstep_command() is None
    c.on_pose(2, 0, np.array([0.3, 0.4, 0.1]))
    assert c.lockstep_command().tick == 0


def test_repeated_own_pose_is_not_observed_twice():
    c = core()
    feed_tick(c, 0)
    c.lockstep_command()
    assert c.on_pose(2, 0, np.array([0.3, 0.4, 0.1])) is None
    out = c.on_pose(2, DT_NS, np.array([0.3, 0.4, 0.1]))
    assert out.tick == 1


def test_leader_steps_on_its_own_pose_alone():
    c = core(agent=0, neighbours=())
    out = c.on_pose(0, 0, np.array([0.3, 0.4, 0.5]))
    assert out.psi == pytest.approx(0.5)
    assert c.lockstep_command() is not None


def test_goal_phase_follows_the_tick():
    c = core()
    assert c.desired_at(299) == pytest.approx([0.5, 0.6])
    assert c.desired_at(300) == pytest.approx([0.1, 0.1])
    assert c.tick_of(300 * DT_NS + 3) == 300


def test_unknown_agents_and_nan_are_refused():
    c = core()
    with pytest.raises(InputError, match='does not observe'):
        c.on_pose(3, 0, np.array([0.0, 0.0, 0.0]))
    with pytest.raises(InputError, match='not finite'):
        c.on_pose(1, 0, np.array([math.nan, 0.0, 0.0]))
    with pytest.raises(InputError, match='not finite'):
        c.on_state(0, 0, np.array([0.0, 0.0]), math.inf)
    assert c.state is None  # nothing was used


def test_free_running_needs_fresh_neighbour_inputs():
    c = core(lockstep=False)
    c.on_pose(2, 10 * DT_NS, np.array([0.3, 0.4, 0.1]))
    command, problem = c.free_running_command(10 * DT_NS, 250_000_000)
    assert command is None and 'pose of agent 1' in problem and 'state of agent 0' in problem
    feed_tick(c, 11)
    command, problem = c.free_running_command(11 * DT_NS, 250_000_000)
    assert problem == '' and command.tick == 11
    c.on_pose(2, 100 * DT_NS, np.array([0.3, 0.4, 0.1]))
    command, problem = c.free_running_command(100 * DT_NS, 250_000_000)
    assert command is None and 'stale' in problem


def test_free_running_stale_neighbour_state_stops_the_robot():
    """A neighbour that stopped (SIGSTOP) keeps its last state on the wire; it must not be used."""
    c = core(lockstep=False)
    feed_tick(c, 10)
    assert c.free_running_command(10 * DT_NS, 250_000_000)[1] == ''
    later = 30 * DT_NS  # 0.4 s later: fresh poses of everyone, but no new state of agent 1 or 0
    for j in (2, 1, 0):
        c.on_pose(j, later, np.array([0.3, 0.4, 0.1]), now_ns=later)
    command, problem = c.free_running_command(later, 250_000_000)
    assert command is None and 'state of agent 1' in problem and 'state of agent 0' in problem


def test_a_pose_from_the_future_is_refused_and_does_not_silence_the_agent():
    c = core(lockstep=False)
    with pytest.raises(InputError, match='in the future'):
        c.on_pose(2, 1000 * 10**9, np.array([0.3, 0.4, 0.1]), now_ns=0)
    out = feed_tick(c, 3)  # the real poses that follow are used
    assert out is not None and out.tick == 3
    assert c.free_running_command(3 * DT_NS, 250_000_000)[1] == ''
    with pytest.raises(InputError, match='in the future'):
        c.on_state(1, 4, np.array([0.1, 0.2]), 0.0, now_ns=3 * DT_NS, stamp_ns=3 * DT_NS + 10**9)


def test_lockstep_ticks_come_one_by_one_and_far_future_ticks_are_refused():
    c = core()
    with pytest.raises(InputError, match='one by one'):
        c.on_pose(2, 1 * DT_NS, np.array([0.3, 0.4, 0.1]))  # tick 1 before tick 0
    feed_tick(c, 0)
    with pytest.raises(InputError, match='ahead'):
        c.on_pose(1, 50_000 * DT_NS, np.array([0.1, 0.2, 0.0]))
    with pytest.raises(InputError, match='ahead'):
        c.on_state(1, 7, np.array([0.1, 0.2]), 0.0)
    assert len(c._ticks) <= 2  # nothing of the far future was kept
    assert c.lockstep_command().tick == 0
    assert feed_tick(c, 1).tick == 1


def test_absurd_positions_are_refused():
    c = core()
    with pytest.raises(InputError, match='plausible region'):
        c.on_pose(2, 0, np.array([1e6, 0.4, 0.1]))
    with pytest.raises(InputError, match='plausible region'):
        c.on_state(1, 0, np.array([0.1, -1e3]), 0.0)
    with pytest.raises(InputError, match='as its own'):
        c.on_state(2, 0, np.array([0.1, 0.2]), 0.0)
    assert c.state is None
    unbounded = core(bounds=InputBounds())
    assert unbounded.on_pose(2, 0, np.array([1e6, 0.4, 0.1])) is not None


# -- free-running: late and missing neighbour data (NeighbourPolicy) --------------------------------


def free_core(policy=None, agent=2, neighbours=(1, 0)):
    return AgentCore(agent, list(neighbours), PARAMS, [(0, np.array([0.5, 0.6]))], 0, lockstep=False, bounds=ARENA,
                     policy=policy)


def test_a_state_is_paired_with_the_neighbours_pose_of_its_own_stamp():
    c = free_core()
    for tick in (10, 11):
        for j in (1, 0):
            c.on_pose(j, tick * DT_NS, np.array([0.1 * j, 0.2, 0.1 * tick]), now_ns=tick * DT_NS)
    for j in (1, 0):
        c.on_state(j, 10, np.array([0.1 * j, 0.2]), 0.3, now_ns=11 * DT_NS, stamp_ns=10 * DT_NS)
    stamp, pose, estimate, psi = c.consistent_pair(1)
    assert stamp == 10 * DT_NS and pose[2] == pytest.approx(1.0) and psi == 0.3  # not the newer pose of tick 11
    c.on_pose(2, 11 * DT_NS, np.array([0.3, 0.4, 0.1]), now_ns=11 * DT_NS)
    command, problem = c.free_running_command(11 * DT_NS, 250_000_000)
    assert problem == '' and command.tick == 11
    latest = free_core(NeighbourPolicy('latest'))
    assert latest.policy.pairing == 'latest'
    with pytest.raises(ValueError, match='pairing'):
        NeighbourPolicy('newest')


def test_the_pair_history_keeps_the_newest_of_each_and_their_newest_common_stamp_in_any_arrival_order():
    rng = np.random.default_rng(5)
    history, poses, states = PairHistory(), {}, {}

    def add(which: str, stamp: int) -> None:
        mine = poses if which == 'pose' else states
        (history.add_pose if which == 'pose' else history.add_state)(stamp, stamp)
        mine[stamp] = stamp
        while len(mine) > HISTORY:  # the rule checked in full: forget the oldest stamp
            del mine[min(mine)]
        assert history.poses == poses and history.states == states
        assert list(history.poses) == sorted(poses) and list(history.states) == sorted(states)
        assert history.paired == max(poses.keys() & states.keys(), default=None)

    for tick in range(2000):
        for which in sorted(('pose', 'state'), key=lambda _: rng.random()):
            if rng.random() < 0.8:  # else lost
                add(which, tick - int(rng.integers(1, 2 * HISTORY)) if rng.random() < 0.1 else tick)  # late, repeat
    assert history.paired is not None
    for tick in range(2000, 2000 + HISTORY):  # states stop: the last pair is forgotten with its pose
        add('pose', tick)
    assert history.paired is None


def test_an_old_pair_is_held_while_the_neighbour_talks_and_a_silent_neighbour_stops_the_robot():
    c = free_core(NeighbourPolicy(hold=1.0))
    feed = 10
    for j in (1, 0):
        c.on_pose(j, feed * DT_NS, np.array([0.1 * j, 0.2, 0.0]), now_ns=feed * DT_NS)
        c.on_state(j, feed, np.array([0.1 * j, 0.2]), 0.0, now_ns=feed * DT_NS, stamp_ns=feed * DT_NS)
    # 0.6 s later: newer states keep arriving but their poses were lost: the pair of tick 10 is held.
    now = 40 * DT_NS
    for j in (1, 0):
        c.on_state(j, 39, np.array([0.1 * j, 0.2]), 0.0, now_ns=now, stamp_ns=39 * DT_NS)
    c.on_pose(2, now, np.array([0.3, 0.4, 0.1]), now_ns=now)
    assert c.free_running_command(now, 250_000_000)[1] == ''
    # 1.2 s after tick 10: held too long.
    now = 70 * DT_NS
    for j in (1, 0):
        c.on_state(j, 69, np.array([0.1 * j, 0.2]), 0.0, now_ns=now, stamp_ns=69 * DT_NS)
    c.on_pose(2, now, np.array([0.3, 0.4, 0.1]), now_ns=now)
    command, problem = c.free_running_command(now, 250_000_000)
    assert command is None and 'state of agent 1 (the newest with its pose is 1.20 s old)' in problem
    # A neighbour whose states stopped arriving (by arrival time, not stamp) stops the robot at once.
    for j in (1, 0):
        c.on_pose(j, 71 * DT_NS, np.array([0.1 * j, 0.2, 0.0]), now_ns=71 * DT_NS)
    c.on_state(0, 71, np.array([0.0, 0.2]), 0.0, now_ns=71 * DT_NS, stamp_ns=71 * DT_NS)
    c.on_state(1, 71, np.array([0.1, 0.2]), 0.0, now_ns=71 * DT_NS, stamp_ns=71 * DT_NS)
    now = 86 * DT_NS  # 0.3 s without any state of agent 1 or 0
    c.on_pose(2, now, np.array([0.3, 0.4, 0.1]), now_ns=now)
    command, problem = c.free_running_command(now, 250_000_000)
    assert command is None and 'state of agent 1 (none for 0.30 s)' in problem


def test_own_pose_prediction_carries_the_pose_by_the_commands_sent_and_is_off_for_a_prompt_pose():
    c = free_core(agent=0, neighbours=())  # the leader: steps on its own pose alone
    sent = {}
    for tick in (0, 1):  # prompt poses: commands sent at 0 and 20 ms
        c.on_pose(0, tick * DT_NS, np.array([0.5, 0.5, 0.0]), now_ns=tick * DT_NS)
        command, _ = c.free_running_command(tick * DT_NS, 250_000_000)
        sent[20 * tick] = (command.linear, command.angular)
    assert sent[20] != (0.0, 0.0)
    # A pose that arrives within the tick it was taken: nothing to predict.
    assert np.allclose(c.predict_own_pose(DT_NS, np.array([0.5, 0.5, 0.0]), DT_NS + 1_000_000), [0.5, 0.5, 0.0])
    # Taken 60 ms before it arrived: the commands already sent move it over the simulator's ticks at
    # 40 .. 120 ms, before a command sent now (at 80 ms) lands, 60 ms later.
    predicted = c.predict_own_pose(DT_NS, np.array([0.5, 0.5, 0.0]), DT_NS + 60_000_000)
    expected = np.array([0.5, 0.5, 0.0])
    for step_ms in (40, 60, 80, 100, 120):
        # each tick drives the newest command sent 60 ms (the pose's delay) before it, if any
        v, w = max(((t, c) for t, c in sent.items() if t <= step_ms - 60), default=(0, (0.0, 0.0)))[1]
        expected = integrate_unicycle(expected, v, w, PARAMS.dt)
    assert np.allclose(predicted, expected)
    assert not np.allclose(predicted, [0.5, 0.5, 0.0])


def test_the_published_psi_is_as_of_the_pose_of_its_stamp():
    c = free_core(agent=0, neighbours=())
    for tick in (0, 1):
        c.on_pose(0, tick * DT_NS, np.array([0.5, 0.5, 0.8]), now_ns=tick * DT_NS)
        command, _ = c.free_running_command(tick * DT_NS, 250_000_000)
    assert abs(command.angular) > 1.0  # turning: the prediction changes the heading
    predicted = c.predict_own_pose(2 * DT_NS, np.array([0.5, 0.5, 1.0]), 2 * DT_NS + 80_000_000)
    assert abs(predicted[2] - 1.0) > 0.05
    late = c.on_pose(0, 2 * DT_NS, np.array([0.5, 0.5, 1.0]), now_ns=2 * DT_NS + 80_000_000)
    assert c.state.psi == pytest.approx(predicted[2])  # the leader's psi is its (predicted) heading
    assert late.psi == pytest.approx(1.0)  # what it tells the neighbours goes with its pose of that stamp


def test_in_the_network_model_loss_and_delay_break_the_old_agent_and_not_the_new_one():
    """20 % loss and 50 ms delay between three hosts (tests/netsim.py, deterministic): the agents of
    before (newest pose and state, no prediction) never converge; those of now do."""
    from netsim import Network, free_running

    from iocs_agent.scenario import load_scenario

    sc = load_scenario(SCENARIOS / 'circle_4.yaml', ['run.mode=free'])
    hosts = [0, 1, 1, 2]
    new = free_running(sc, hosts, Network(loss=0.2, delay=0.05, seed=1), NeighbourPolicy(), max_ticks=1000, seed=1)
    old = free_running(sc, hosts, Network(loss=0.2, delay=0.05, seed=1), NeighbourPolicy('latest', predict_own=False),
                       max_ticks=1000, seed=1)
    assert new.converged_tick is not None and new.converged_tick < 400, new
    assert old.converged_tick is None, old
    clean = free_running(sc, hosts, Network(), NeighbourPolicy(), max_ticks=1000, seed=1)
    assert clean.converged_tick is not None and clean.converged_tick < new.converged_tick


def test_lockstep_lost_robots_stop_for_the_tick_and_the_run_goes_on():
    """Through a camera in lock-step: a robot the frame does not show, or that does not see a
    neighbour, commands a stop for that tick; the next tick is computed as usual."""
    c = core()
    assert c.on_lost(2, 0) is None  # not seen before its first pose: nothing to publish
    c.on_pose(1, 0, np.array([0.1, 0.2, 0.0]))
    c.on_pose(0, 0, np.array([0.0, 0.2, 0.0]))
    stop = c.lockstep_command()
    assert stop.tick == 0 and (stop.linear, stop.angular) == (0.0, 0.0)
    assert c.state is None
    feed_tick(c, 1)
    stepped = c.lockstep_command()
    assert stepped.tick == 1 and np.any(c.state.intermediate_point != 0)  # the law ran: its virtual point moved
    # Tick 2: agent 0 is lost; agent 2 sees itself and agent 1 but must not drive.
    held = c.on_pose(2, 2 * DT_NS, np.array([0.3, 0.4, 0.1]))
    c.on_pose(1, 2 * DT_NS, np.array([0.1, 0.2, 0.0]))
    assert c.lockstep_command() is None  # agent 0 not reported yet
    c.on_lost(0, 2 * DT_NS)
    assert (c.lockstep_command().linear, c.stepped_tick) == (0.0, 2)
    # Tick 3: agent 2 itself is lost: it republishes its state of the last observed tick with tick 3.
    again = c.on_lost(2, 3 * DT_NS)
    assert again.tick == 3 and np.array_equal(again.position_estimate, held.position_estimate)
    c.on_pose(1, 3 * DT_NS, np.array([0.1, 0.2, 0.0]))
    c.on_pose(0, 3 * DT_NS, np.array([0.0, 0.2, 0.0]))
    assert c.lockstep_command().linear == 0.0
    assert feed_tick(c, 4).tick == 4 and c.lockstep_command().tick == 4


# -- the safety stage ---------------------------------------------------------------------------

BARRIER = SafetyParams(kind='barrier')
FIELD = Arena(1.6, 1.2)
START = np.array([0.3, 0.6, 0.0])  # the leader, facing its goal straight ahead


def leader(safety=BARRIER, lockstep=True):
    return AgentCore(0, [], PARAMS, [(0, np.array([0.8, 0.6]))], 0, lockstep=lockstep, bounds=ARENA,
                     safety=safety, arena=FIELD)


def drive(c, ticks, sensed):
    """Lock-step ticks 0..ticks-1 at START with the same sensing; the last command."""
    for k in range(ticks):
        c.on_pose(0, k * DT_NS, START)
        c.on_nearby(k * DT_NS, sensed)
        command = c.lockstep_command()
    return command


def test_with_the_safety_stage_lockstep_waits_for_the_sensing_of_the_tick():
    c = leader()
    c.on_pose(0, 0, START)
    assert c.lockstep_command() is None  # every input but the nearby robots
    c.on_nearby(DT_NS, np.zeros((0, 3)))  # the next tick's sensing does not count
    assert c.lockstep_command() is None
    c.on_nearby(0, np.zeros((0, 3)))
    assert c.lockstep_command().tick == 0


def test_the_stage_changes_the_command_only_for_a_robot_in_the_way():
    plain = AgentCore(0, [], PARAMS, [(0, np.array([0.8, 0.6]))], 0, bounds=ARENA)
    for k in range(4):
        plain.on_pose(0, k * DT_NS, START)
        free = plain.lockstep_command()
    far = drive(leader(), 4, np.array([[-0.25, 0.1, 0.0]]))  # behind on the left
    near = drive(leader(), 4, np.array([[0.1, 0.0, math.pi]]))  # 0.1 m ahead, facing us
    assert free.linear > 0.3  # the law drives forward here
    assert (far.linear, far.angular) == (free.linear, free.angular)
    assert near.linear < 0.5 * free.linear
    assert not math.isclose(near.angular, 0.0)  # and passes it on the right


def test_bad_sensing_is_refused():
    c = leader()
    for bad in ([[math.nan, 0.0, 0.0]], [[0.1, math.inf, 0.0]]):
        with pytest.raises(InputError, match='not finite'):
            c.on_nearby(0, np.array(bad))
    with pytest.raises(InputError, match='ahead'):
        c.on_nearby(50 * DT_NS, np.zeros((0, 3)))  # lock-step: far ahead of the agent
    with pytest.raises(InputError, match='not finite'):
        c.on_proximity(np.array([[math.nan, 0.0, 0.0]]), 0)
    for absurd in (c.on_nearby, lambda stamp, points: c.on_proximity(points, stamp)):
        with pytest.raises(InputError, match='1e\\+06 m away, farther than the plausible region'):
            absurd(0, np.array([[0.1, 0.0, 0.0], [1e6, 0.0, 0.0]]))
    c.on_nearby(0, np.array([[2.5, 0.0, 0.0]]))  # far, but on the table's scale: kept (not sensed by the stage)


def test_free_running_stale_sensing_stops_the_robot():
    c = leader(lockstep=False)
    c.on_nearby(10 * DT_NS, np.zeros((0, 3)), now_ns=10 * DT_NS)
    c.on_pose(0, 10 * DT_NS, START, now_ns=10 * DT_NS)
    assert c.free_running_command(10 * DT_NS, 250_000_000)[1] == ''
    c.on_pose(0, 30 * DT_NS, START, now_ns=30 * DT_NS)  # 0.4 s on: a fresh pose, the sensing of tick 10
    command, problem = c.free_running_command(30 * DT_NS, 250_000_000)
    assert command is None and 'nearby robots' in problem


def test_fresh_ir_points_are_avoided_and_old_ones_forgotten():
    speeds = []
    for read_at in (None, 0, -int(1e9)):  # no IR point, one read now, one read 1 s ago
        c = leader(lockstep=False)
        for k in range(4):
            now = k * DT_NS
            c.on_nearby(now, np.zeros((0, 3)), now_ns=now)
            if read_at is not None:
                c.on_proximity(np.array([[0.05, 0.0, 0.0]]), now + read_at)  # touching the front
            c.on_pose(0, now, START, now_ns=now)
            command, problem = c.free_running_command(now, 250_000_000)
            assert problem == ''
        speeds.append(command.linear)
    no_points, fresh, old = speeds
    assert no_points > 0.3 and fresh <= 1e-9 and old == no_points


def test_a_robot_held_still_escapes_and_a_lost_tick_forgets_the_escape():
    import dataclasses

    c = leader(safety=dataclasses.replace(BARRIER, right_hand_bias=0.0))
    head_on = np.array([[0.119, 0.0, math.pi]])  # its controlled point exactly the safe distance ahead: h = 0
    after, _ = BARRIER.escape_steps(PARAMS.dt)

    def tick(k):
        c.on_pose(0, k * DT_NS, START)
        c.on_nearby(k * DT_NS, head_on)
        return c.lockstep_command()

    held = [tick(k) for k in range(after + 1)]  # the law's first command (tick 0) is zero: held from tick 1
    assert all(abs(h.linear) < 1e-12 and abs(h.angular) < 1e-12 for h in held) and c.escapes == 1
    escaping = tick(after + 1)
    assert abs(escaping.linear) < 1e-12 and escaping.angular < -1.0  # slides right: turns right on the spot
    c.on_lost(0, (after + 2) * DT_NS)  # the camera missed the robot: stopped, the escape forgotten
    assert c.lockstep_command().angular == 0.0
    again = tick(after + 3)
    assert abs(again.angular) < 1e-12 and c.escapes == 1  # held again, from the start


# -- the law's steps of several agents taken together (packed lock-step agents) ----------------------

# Degrees 0 to 9: agents of one degree are stepped in one call; from 8 neighbours on numpy sums pairwise.
GRAPH = {i: tuple(range(i - 1, -1, -1)) for i in range(10)}


def fleet():
    return {i: AgentCore(i, list(nbrs), PARAMS, [(0, np.array([0.2 + 0.3 * i, 0.5]))], 0) for i, nbrs in GRAPH.items()}


def feed_fleet(cores, tick, rng):
    """One tick: every agent's own pose, then the neighbours' poses and states, from random poses."""
    poses = {i: np.array([*rng.uniform(0.1, 1.1, 2), rng.uniform(-3, 3)]) for i in cores}
    states = {i: cores[i].on_pose(i, tick * DT_NS, poses[i]) for i in cores}
    for c in cores.values():
        for j in c.neighbours:
            c.on_pose(j, tick * DT_NS, poses[j])
            c.on_state(j, tick, states[j].position_estimate, states[j].psi)


def test_steps_taken_together_equal_steps_taken_one_by_one():
    alone, together = fleet(), fleet()
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    for tick in range(30):
        feed_fleet(alone, tick, rng_a)
        feed_fleet(together, tick, rng_b)
        one_by_one = [alone[i].lockstep_command() for i in GRAPH]
        batched = step_together([together[i].lockstep_inputs() for i in GRAPH])
        assert batched == one_by_one  # CommandOut: tick, stamp and the command, exactly
        for i in GRAPH:
            a, b = alone[i].state, together[i].state
            assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__), (tick, i)
            assert together[i].stepped_tick == tick


def test_agents_of_other_control_parameters_are_stepped_apart():
    cores = fleet()
    other = AgentCore(1, [0], ControlParams(iocs=False), [(0, np.array([0.5, 0.5]))], 0)
    cores[1] = other
    alone = fleet()
    alone[1] = AgentCore(1, [0], ControlParams(iocs=False), [(0, np.array([0.5, 0.5]))], 0)
    default = fleet()  # agent 1 with IOCS: its commands must differ, or this test shows nothing
    rngs = [np.random.default_rng(2) for _ in range(3)]
    differs = False
    for tick in range(10):  # psi is 0 at tick 0: only later ticks tell IOCS on from off
        for cores_, rng in zip((cores, alone, default), rngs, strict=True):
            feed_fleet(cores_, tick, rng)
        commands = step_together([cores[i].lockstep_inputs() for i in GRAPH])
        assert commands == [alone[i].lockstep_command() for i in GRAPH]
        differs |= default[1].lockstep_command() != commands[1]
        for i in GRAPH:
            if i != 1:
                default[i].lockstep_command()
    assert differs


def batched_fleet():
    """The fleet, agents 0-3 members of one batch, fed tick 0."""
    cores, batch = fleet(), StepBatch()
    for i in range(4):
        batch.join(i)
    feed_fleet(cores, 0, np.random.default_rng(1))
    return cores, batch


def test_a_batch_waits_for_every_member_and_takes_a_stop_as_it_is():
    cores, batch = batched_fleet()
    assert batch.offer(0, cores[0].lockstep_inputs()) == []
    assert batch.offer(1, cores[1].lockstep_inputs()) == []
    stop = CommandOut(tick=0, stamp_ns=0, linear=0.0, angular=0.0)  # agent 2 lost its robot this tick
    lone = StepBatch()
    lone.join(2)
    assert lone.offer(2, stop) == [(2, stop)]  # only stops: no step to take
    assert batch.offer(2, stop) == []
    assert batch.waiting
    out = dict(batch.offer(3, cores[3].lockstep_inputs()))
    assert sorted(out) == [0, 1, 2, 3] and out[2] is stop and not batch.waiting
    assert all(out[i].tick == 0 and cores[i].stepped_tick == 0 for i in (0, 1, 3))


def test_a_member_late_after_a_partial_flush_is_computed_at_once():
    cores, batch = batched_fleet()
    for i in (0, 1, 2):
        batch.offer(i, cores[i].lockstep_inputs())
    assert [m for m, _ in batch.flush()] == [0, 1, 2]  # the partial flush (a timer in the node)
    (late,) = batch.offer(3, cores[3].lockstep_inputs())  # the others have their tick 0: nothing to wait for
    assert late[0] == 3 and late[1].tick == 0


def test_a_member_that_leaves_no_longer_holds_the_batch():
    cores, batch = batched_fleet()
    for i in (0, 1, 2):
        batch.offer(i, cores[i].lockstep_inputs())
    assert [m for m, _ in batch.leave(3)] == [0, 1, 2]  # agent 3 stopped for good
    assert batch.members == [0, 1, 2]


def test_a_waiting_member_whose_next_tick_begins_gets_the_waiting_steps_taken_first():
    """What the node does before observing a new own pose: the last tick's step must be in the state."""
    cores = fleet()
    batch = StepBatch()
    for i in (0, 1):
        batch.join(i)
    rng = np.random.default_rng(1)
    feed_fleet(cores, 0, rng)
    batch.offer(0, cores[0].lockstep_inputs())
    assert batch.has_offered(0) and not batch.has_offered(1)
    before = cores[0].state
    assert [(m, c.tick) for m, c in batch.flush()] == [(0, 0)]
    assert cores[0].state is not before and cores[0].stepped_tick == 0
    feed_fleet({0: cores[0]}, 1, rng)
    # Agent 1 missed tick 0 altogether (free-running: no pose): tick 1 does not wait for it.
    assert [(m, c.tick) for m, c in batch.offer(0, cores[0].lockstep_inputs())] == [(0, 1)]


def free_running_pair() -> tuple[StepBatch, Callable[[int, int], list[tuple[int, int]]]]:
    """Two free-running leaders in one batch, and ``offer(agent, tick)``: its pose of ``tick`` taken and its
    inputs offered; returns ``(member, tick)`` of the commands that completes."""
    cores = {i: AgentCore(i, [], PARAMS, [(0, np.array([0.5, 0.5]))], 0, lockstep=False) for i in (0, 1)}
    batch = StepBatch()
    for i in cores:
        batch.join(i)

    def offer(i: int, tick: int) -> list[tuple[int, int]]:
        cores[i].on_pose(i, tick * DT_NS, np.array([0.2 * i + 0.1, 0.3, 0.0]), now_ns=tick * DT_NS)
        ready, problem = cores[i].free_running_inputs(tick * DT_NS, 250_000_000)
        assert problem == ''
        return [(m, c.tick) for m, c in batch.offer(i, ready)]

    return batch, offer


def test_a_member_without_poses_holds_the_others_back_one_tick_only():
    """Free-running: agent 1's poses stop after tick 0; agent 0 waits for it in tick 1 (until the node's
    timer flushes), not in tick 2."""
    batch, offer = free_running_pair()
    assert offer(0, 0) == [] and offer(1, 0) == [(0, 0), (1, 0)]
    assert offer(0, 1) == []  # agent 1 commanded in tick 0: it may only be late
    assert [(m, c.tick) for m, c in batch.flush()] == [(0, 1)]
    assert offer(0, 2) == [(0, 2)]  # agent 1 missed tick 1: not waited for
    assert offer(1, 3) == []  # back: it waits for agent 0, which commanded in tick 2
    assert offer(0, 3) == [(1, 3), (0, 3)]


def test_a_tick_that_every_member_missed_does_not_split_the_next_one():
    """Free-running, the process late for every pose of tick 1 (its members take tick 2's): tick 2 is
    still one step of both, not two steps of one (which cost several times the CPU and fell further behind)."""
    _, offer = free_running_pair()
    assert offer(0, 0) == [] and offer(1, 0) == [(0, 0), (1, 0)]
    assert offer(0, 2) == []  # agent 1 commanded in the last tick anyone did: it is waited for
    assert offer(1, 2) == [(0, 2), (1, 2)]
    assert offer(1, 5) == [] and offer(0, 5) == [(1, 5), (0, 5)]


class _RuleBatch:
    """StepBatch's rule as written in its docstring, checked in full at every call (the reference)."""

    def __init__(self, members):
        self.members, self.offered, self.done = list(members), {}, {}

    def flush(self):
        out, self.offered = list(self.offered.items()), {}
        for m, item in out:
            self.done[m] = item.tick
        return out

    def complete(self):
        if not self.offered:
            return []
        tick = max(item.tick for item in self.offered.values())
        last = max((d for d in self.done.values() if d < tick), default=-1)
        if all(m in self.offered or not last <= self.done.get(m, -1) < tick for m in self.members):
            return self.flush()
        return []

    def offer(self, m, item):
        out = self.flush() if m in self.offered else []
        self.offered[m] = item
        return out + self.complete()

    def skip(self, m, tick):
        out = self.flush() if m in self.offered else []
        self.done[m] = max(self.done.get(m, -1), tick)
        return out + self.complete()

    def leave(self, m):
        if m in self.members:
            self.members.remove(m)
        self.offered.pop(m, None)
        self.done.pop(m, None)
        return self.complete()


@pytest.mark.parametrize('seed', range(5))
def test_step_batch_answers_as_its_rule_checked_in_full_at_every_call(seed):
    """The batch resumes its check where the last offer's stopped: over random offers, stops, late and
    missed ticks, flushes and leaving members it completes exactly when the full rule says so."""
    rng = np.random.default_rng(seed)
    batch, rule = StepBatch(), _RuleBatch(range(8))
    for m in range(8):
        batch.join(m)
    tick, completed = 0, 0
    for _ in range(3000):
        action = rng.random()
        m = int(rng.integers(8))
        if action < 0.7:
            item = CommandOut(tick - int(rng.random() < 0.1), 0, 0.0, 0.0)  # now and then a late tick
            got, want = batch.offer(m, item), rule.offer(m, item)
        elif action < 0.85:
            got, want = batch.skip(m, tick), rule.skip(m, tick)
        elif action < 0.9:
            got, want = batch.flush(), rule.flush()
        elif action < 0.905:
            got, want = batch.leave(m), rule.leave(m)
        elif action < 0.91:
            if m in rule.members:
                continue
            batch.join(m)  # a member that left comes back (e.g. restarted)
            rule.members.append(m)
            got = want = []
        else:
            tick += int(rng.integers(1, 3))  # the next tick, or one that every member missed
            continue
        assert [(k, c.tick) for k, c in got] == [(k, c.tick) for k, c in want]
        completed += len(got) > 0
    assert completed > 300  # the sequence did complete ticks, not only wait


def test_free_running_steps_taken_together_equal_steps_taken_one_by_one():
    """Free-running (own-pose prediction on): the commands, states and the commands kept for the next
    prediction are the same whether the steps are taken alone or together."""

    def free_fleet():
        return {i: AgentCore(i, list(nbrs), PARAMS, [(0, np.array([0.2 + 0.3 * i, 0.5]))], 0, lockstep=False)
                for i, nbrs in GRAPH.items()}

    alone, together = free_fleet(), free_fleet()
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    for tick in range(20):
        now = tick * DT_NS + 7_000_000  # 7 ms after the stamps: the prediction carries the own pose forward
        for cores, rng in ((alone, rng_a), (together, rng_b)):
            poses = {i: np.array([*rng.uniform(0.1, 1.1, 2), rng.uniform(-3, 3)]) for i in cores}
            states = {i: cores[i].on_pose(i, tick * DT_NS, poses[i], now_ns=now) for i in cores}
            for c in cores.values():
                for j in c.neighbours:
                    c.on_pose(j, tick * DT_NS, poses[j], now_ns=now)
                    c.on_state(j, tick, states[j].position_estimate, states[j].psi, now_ns=now,
                               stamp_ns=tick * DT_NS)
        one_by_one = [alone[i].free_running_command(now, 250_000_000) for i in GRAPH]
        ready = [together[i].free_running_inputs(now, 250_000_000) for i in GRAPH]
        assert all(problem == '' for _, problem in ready)
        assert step_together([r for r, _ in ready]) == [c for c, _ in one_by_one]
        for i in GRAPH:
            assert alone[i]._sent == together[i]._sent
            assert np.array_equal(alone[i].state.position_estimate, together[i].state.position_estimate)


# -- the own poses of several agents observed together (packed free-running agents) ------------------

NID = ControlParams(strategy=Strategy.NID)


def free_fleet():
    """Free-running agents of GRAPH, agents 3 and 6 with other control parameters (observed apart)."""
    return {i: AgentCore(i, list(nbrs), NID if i in (3, 6) else PARAMS, [(0, np.array([0.2 + 0.1 * i, 0.5]))], 0,
                         lockstep=False, bounds=ARENA) for i, nbrs in GRAPH.items()}


def same_states(a, b):
    return a.keys() == b.keys() and all(
        a[i].tick == b[i].tick and a[i].stamp_ns == b[i].stamp_ns and a[i].psi == b[i].psi
        and all(np.array_equal(getattr(a[i], f), getattr(b[i], f))
                for f in ('position_estimate', 'intermediate_point', 'held_target')) for i in a)


def test_own_poses_observed_together_equal_poses_observed_one_by_one_with_the_prediction():
    alone, together = free_fleet(), free_fleet()
    rng = np.random.default_rng(8)
    predicted = 0
    published = {}
    for tick in range(1, 40):
        stamp = tick * DT_NS
        now = stamp + int(rng.integers(0, 3 * DT_NS))  # late poses: the prediction carries them up to 5 ticks
        poses = {i: np.array([*rng.uniform(0.2, 1.0, 2), rng.uniform(-3, 3)]) for i in GRAPH}
        for cores in (alone, together):
            for c in cores.values():
                for j in c.neighbours:
                    c.on_pose(j, stamp, poses[j], now_ns=now)
                    if j in published:
                        c.on_state(j, tick - 1, published[j].position_estimate, published[j].psi, now_ns=now,
                                   stamp_ns=stamp - DT_NS)
        one_by_one = {i: alone[i].on_pose(i, stamp, poses[i], now_ns=now) for i in GRAPH}
        inputs = {i: together[i].own_pose_inputs(stamp, poses[i], now_ns=now) for i in GRAPH}
        assert together[4].free_running_inputs(now, 250_000_000) == (None, 'no new own pose')  # not observed yet
        assert together[4].own_pose_inputs(stamp, poses[4], now_ns=now) is None  # a repeat
        batched = dict(zip(GRAPH, observe_together(list(inputs.values())), strict=True))
        assert same_states(batched, one_by_one), tick
        predicted += any(not np.array_equal(alone[i]._own_used, poses[i]) for i in GRAPH)
        for i in GRAPH:
            a, b = alone[i].state, together[i].state
            assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__), (tick, i)
            assert alone[i].free_running_command(now, 250_000_000) == together[i].free_running_command(now, 250_000_000)
        published = one_by_one
    assert predicted > 10  # the prediction was at work, or this shows less than it says


def test_an_observation_batch_waits_for_every_member_and_hands_back_each_state():
    cores = free_fleet()
    batch = ObserveBatch()
    for i in (0, 1, 2):
        batch.join(i)
    poses = {i: np.array([0.3 + 0.1 * i, 0.5, 0.2 * i]) for i in (0, 1, 2)}
    assert batch.offer(0, cores[0].own_pose_inputs(DT_NS, poses[0])) == []
    assert batch.offer(2, cores[2].own_pose_inputs(DT_NS, poses[2])) == []
    assert cores[0].state is None  # not observed before the last member's pose
    out = dict(batch.offer(1, cores[1].own_pose_inputs(DT_NS, poses[1])))
    assert sorted(out) == [0, 1, 2] and all(out[i].tick == 1 and cores[i].state is not None for i in out)
    assert not any(cores[i]._unobserved for i in out)
    with pytest.raises(RuntimeError, match='before tick 2 was observed'):  # the pack's order (begin_tick) broken
        cores[0].own_pose_inputs(2 * DT_NS, poses[0]), cores[0].own_pose_inputs(3 * DT_NS, poses[0])
    assert np.array_equal(cores[0].state.position_estimate, poses[0][:2])  # the leader's first pose
