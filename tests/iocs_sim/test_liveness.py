"""The deadlock detector on hand-made sequences: stalled only when nothing moves and nothing improves."""

import numpy as np
import pytest

from iocs_sim.liveness import LivenessParams, start, update

PARAMS = LivenessParams(window=1.0, progress=0.005, still=0.01)
DT = 0.02


def feed(positions, errors):
    """Feed (ticks, N, 2) positions and (ticks, N) errors from tick 0; the stalled flag per tick."""
    state = start(positions[0], errors[0])
    flags = [False]
    for k in range(1, len(positions)):
        state, stalled = update(PARAMS, state, positions[k], errors[k], k * DT)
        flags.append(bool(stalled))
    return np.array(flags)


def still(ticks, n=2):
    return np.zeros((ticks, n, 2)) + np.arange(n)[None, :, None]


def test_still_and_no_progress_stalls_after_exactly_the_window():
    ticks = 120
    flags = feed(still(ticks), np.full((ticks, 2), 0.3))
    assert not flags[:50].any()  # 49 ticks = 0.98 s
    assert flags[50:].all()  # from 1 s on


def test_tiny_jitter_is_still_but_motion_is_not():
    ticks = 120
    jitter = still(ticks) + 0.004 * np.sin(np.arange(ticks))[:, None, None]
    assert feed(jitter, np.full((ticks, 2), 0.3))[60:].all()
    moving = still(ticks)
    moving[:, 1, 0] += 0.02 * np.arange(ticks) * DT / 0.1  # robot 1 drives at 0.2 m/s
    assert not feed(moving, np.full((ticks, 2), 0.3)).any()


def test_progress_resets_the_window_and_small_gains_do_not():
    ticks = 200
    errors = np.full((ticks, 2), 0.3)
    errors[80:, 0] = 0.29  # worst error 0.3 -> 0.3 (agent 1 unchanged): no progress
    assert feed(still(ticks), errors)[60:].all()
    errors[80:, 1] = 0.29  # both improve by 10 mm at tick 80: progress
    flags = feed(still(ticks), errors)
    assert flags[50:80].all() and not flags[80:130].any() and flags[130:].all()
    errors = np.full((ticks, 2), 0.3)
    errors -= 0.00006 * np.arange(ticks)[:, None]  # 0.06 mm per tick: 5 mm after 83.3 ticks
    flags = feed(still(ticks), errors)
    assert flags[50:84].all() and not flags[84]  # progress at the tick the gain passes 5 mm


def test_broadcasts_over_rounds_and_take_keeps_rows():
    ticks = 60
    positions = np.stack([still(ticks), still(ticks) + 0.001 * np.arange(ticks)[:, None, None]], axis=1)
    errors = np.full((ticks, 2, 2), 0.3)
    state = start(positions[0], errors[0])
    for k in range(1, ticks):
        state, stalled = update(PARAMS, state, positions[k], errors[k], k * DT)
    assert stalled.tolist() == [True, False]  # round 1 moved 0.059 m
    assert state.take(np.array([1])).anchor.shape == (1, 2, 2)


@pytest.mark.parametrize('bad', [{'window': 0.0}, {'progress': -1.0}, {'still': float('nan')}, {'window': True}])
def test_thresholds_are_validated(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        LivenessParams(**bad)


def drive(goals, poses, bias, ticks):
    """Robots driving straight at their goals (the unicycle law of eq. 22 on the goal, e-puck wheels) through
    the safety stage; returns the poses over time (ticks + 1, N, 3) and the stalled flag at every tick."""
    from iocs_agent.geometry import bearing, rotate
    from iocs_agent.kinematics import WheelLimits, integrate_unicycle, saturate_twist
    from iocs_agent.safety import SafetyParams, safe_command
    from iocs_agent.sensing import nearby_robots
    limits = WheelLimits(0.053, 0.1288)
    params = SafetyParams(kind='barrier', walls='point', right_hand_bias=bias)
    dt = 0.02
    history, flags = [poses], [False]
    state = start(poses[:, :2], np.linalg.norm(poses[:, :2] - goals, axis=-1))
    for k in range(1, ticks + 1):
        ahead = rotate(-poses[:, 2], goals - poses[:, :2])  # the goal in the body frame
        distance = np.hypot(ahead[:, 0], ahead[:, 1])
        v, omega = saturate_twist(np.where(distance > 1e-9, 4.0 * ahead[:, 0], 0.0),
                                  np.where(distance > 1e-9, 25.0 * np.sin(bearing(ahead)), 0.0), limits)
        nearby, near = nearby_robots(poses, params.sensing_radius)
        v, omega, _ = safe_command(params, limits, poses, v, omega, nearby, near, True, None)
        poses = integrate_unicycle(poses, v, omega, dt)
        state, stalled = update(LivenessParams(), state, poses[:, :2], np.linalg.norm(poses[:, :2] - goals, axis=-1),
                                k * dt)
        history.append(poses)
        flags.append(bool(stalled))
    return np.array(history), np.array(flags)


def test_a_robot_held_off_its_goal_by_a_parked_robot_is_stalled():
    # Robot 1's goal is where robot 0 parks: the barrier stops it 0.124 m short, for good.
    poses = np.array([[0.8, 0.6, 0.0], [0.3, 0.6, 0.0]])
    history, flags = drive(np.array([[0.8, 0.6], [0.8, 0.6]]), poses, 0.0, 900)
    assert np.linalg.norm(history[-1, 1, :2] - [0.8, 0.6]) > 0.1
    first = int(np.argmax(flags))
    assert flags[first:].all() and 250 < first < 700  # a few seconds of approach, then 5 s of nothing


def test_with_the_right_hand_bias_robots_facing_each_other_pass_on_their_right():
    poses = np.array([[0.4, 0.6, 0.0], [1.2, 0.6, np.pi]])
    goals = np.array([[1.2, 0.6], [0.4, 0.6]])
    history, flags = drive(goals, poses, 0.5, 1500)
    assert np.all(np.linalg.norm(history[-1, :, :2] - goals, axis=-1) < 0.01)
    # Robot 0 heads +x, its right is -y; robot 1 heads -x, its right is +y.
    assert history[:, 0, 1].min() < 0.6 - 0.03 and history[:, 0, 1].max() < 0.6 + 1e-6
    assert history[:, 1, 1].max() > 0.6 + 0.03 and history[:, 1, 1].min() > 0.6 - 1e-6
    assert not flags[: int(np.argmax(np.all(np.linalg.norm(history[:, :, :2] - goals, axis=-1) < 0.015,
                                            axis=-1)))].any()
