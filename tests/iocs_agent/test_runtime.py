import math

import numpy as np
import pytest

from iocs_agent.law import ControlParams
from iocs_agent.runtime import AgentCore, InputError

DT_NS = 20_000_000
PARAMS = ControlParams()


def core(agent=2, neighbours=(1, 0)):
    return AgentCore(agent, list(neighbours), PARAMS, [(0, np.array([0.5, 0.6])), (300, np.array([0.1, 0.1]))], 0)


def feed_tick(c, tick, own=True, poses=(1, 0), states=(1, 0)):
    out = None
    if own:
        out = c.on_pose(c.agent_id, tick * DT_NS, np.array([0.3, 0.4, 0.1]))
    for j in poses:
        c.on_pose(j, tick * DT_NS, np.array([0.1 * j, 0.2, 0.0]))
    for j in states:
        c.on_state(j, tick, np.array([0.1 * j, 0.2]), 0.0)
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
    c = core()
    c.on_pose(2, 10 * DT_NS, np.array([0.3, 0.4, 0.1]))
    command, problem = c.free_running_command(10 * DT_NS, 250_000_000)
    assert command is None and 'pose of agent 1' in problem and 'state of agent 0' in problem
    feed_tick(c, 11)
    command, problem = c.free_running_command(11 * DT_NS, 250_000_000)
    assert problem == '' and command.tick == 11
    c.on_pose(2, 100 * DT_NS, np.array([0.3, 0.4, 0.1]))
    command, problem = c.free_running_command(100 * DT_NS, 250_000_000)
    assert command is None and 'stale' in problem
