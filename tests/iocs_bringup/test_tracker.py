import numpy as np
import pytest

from iocs_agent.formation import Formation, Phase, two_predecessor_graph
from iocs_agent.law import ControlParams
from iocs_agent.scenario import Arena
from iocs_bringup.tracker import ConvergenceTracker

DESIRED = np.array([[0.8, 0.9], [0.5, 0.6], [0.8, 0.3], [1.1, 0.6]])


def tracker(phases=None, max_ticks=50):
    f = Formation(4, two_predecessor_graph(4), phases or (Phase(0, DESIRED),))
    return ConvergenceTracker(f, ControlParams(), 0.015, max_ticks, Arena(1.6, 1.2))


def feed(t, tick, offset):
    poses = np.hstack([DESIRED + offset, np.zeros((4, 1))])
    for i in range(4):
        t.on_pose(i, tick, poses[i])


def test_first_tick_in_the_box_is_the_convergence_tick():
    t = tracker()
    feed(t, 0, 0.0)  # tick 0 never counts: the run has not moved yet
    for tick in range(1, 5):
        feed(t, tick, 0.1)
    assert not t.done
    feed(t, 5, 0.01)
    assert t.done and t.converged_tick == 5
    assert t.converged.position_error == pytest.approx(np.full(4, 0.01 * np.sqrt(2)))


def test_incomplete_ticks_do_not_count():
    t = tracker()
    for i in range(3):
        t.on_pose(i, 1, np.array([*DESIRED[i], 0.0]))
    assert t.last is None and t.converged_tick is None


def test_dynamic_goal_counts_from_the_last_switch():
    t = tracker((Phase(0, DESIRED), Phase(10, DESIRED + 0.5)))
    feed(t, 3, 0.0)
    assert t.phase_ticks == {0: 3} and not t.done
    feed(t, 12, 0.5)
    assert t.converged_tick == 2


def test_timeout_and_excursion():
    t = tracker(max_ticks=5)
    feed(t, 5, 1.0)
    assert t.done and t.converged_tick is None
    assert t.max_excursion > 0.0


def test_ticks_are_evaluated_in_order_when_messages_arrive_out_of_order():
    t = tracker()
    near = np.hstack([DESIRED, np.zeros((4, 1))])
    for i in range(3):
        t.on_pose(i, 5, near[i])  # tick 5 is in the box, but agent 3's pose of it is late
    for i in range(4):
        t.on_pose(i, 6, near[i])
    assert t.converged_tick is None  # tick 6 waits for tick 5
    t.on_pose(3, 5, near[3])
    assert t.converged_tick == 5 and t.last.tick == 6


def test_a_tick_that_never_completes_is_skipped_after_the_window():
    t = tracker()
    near = np.hstack([DESIRED, np.zeros((4, 1))])
    t.on_pose(0, 1, near[0])  # the rest of tick 1 is lost
    for tick in range(2, 2 + 26):
        for i in range(4):
            t.on_pose(i, tick, near[i] + 0.1)
    assert t.last is not None and t.last.tick == 27


def test_robots_held_still_short_of_the_formation_are_a_deadlock_and_motion_ends_it():
    t = tracker(max_ticks=10_000)
    window_ticks = int(round(t.liveness.window / t.control.dt))
    for tick in range(window_ticks + 5):  # parked 0.1 m off, for longer than the window
        feed(t, tick, 0.1)
    assert t.deadlocked and t.stalls == [t.stalled_since] and window_ticks <= t.stalled_since <= window_ticks + 2
    start = window_ticks + 5
    for k in range(20):  # moving on towards the goal
        feed(t, start + k, 0.1 - 0.004 * k)
    assert not t.deadlocked and t.stalled_since is None and len(t.stalls) == 1


def test_a_formation_that_keeps_moving_is_never_stalled():
    t = tracker(max_ticks=10_000)
    for tick in range(600):  # slowly circling 0.1 m off: moving, no progress
        angle = tick * 0.01
        feed(t, tick, 0.1 * np.array([np.cos(angle), np.sin(angle)]))
    assert t.stalls == [] and not t.deadlocked
