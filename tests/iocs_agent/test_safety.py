"""The safety stage against cases worked out by hand (docs/safety.md).

Common numbers: body radius 0.037 m, projection distance l = 0.02 m, margin 0.01 m, gain 5 /s, so
the controlled point is at (0.02, 0) in the body frame; an obstacle point (not shared) must stay
0.037 + 0.02 + 0.01 = 0.067 m from it, another robot's controlled point 2 (0.037 + 0.02) + 0.01 =
0.124 m. With h = 0.02 m the point may approach at 5 * 0.02 = 0.1 m/s (an obstacle point) or
0.05 m/s (its share of a pair).
"""

import dataclasses
import math

import numpy as np
import pytest

from iocs_agent.kinematics import WheelLimits, twist_to_wheels
from iocs_agent.safety import ESCAPE_MIN_NOMINAL, EscapeState, SafetyParams, in_sensing_range, safe_command
from iocs_agent.scenario import Arena

BARRIER = SafetyParams(kind='barrier', body_radius=0.037, projection_distance=0.02, margin=0.01, gain=5.0,
                       wall_margin=0.005, walls='centre', sensing_radius=0.3, right_hand_bias=0.0)
ARENA = Arena(1.6, 1.2)
MIDDLE = np.array([0.8, 0.6, 0.0])  # far from every wall
C = math.sqrt(0.5)
LIMITS = WheelLimits(axle_length=0.053, max_wheel_speed=0.1288)


def point(x, y, heading=0.0):
    return np.array([x, y, heading])


def filtered(v, omega, obstacles, shared=False, pose=MIDDLE, params=BARRIER, limits=None, arena=ARENA, mask=None,
             memory=None):
    obstacles = np.array(obstacles, dtype=float).reshape(-1, 3)
    mask = np.ones(len(obstacles), dtype=bool) if mask is None else np.asarray(mask)
    return safe_command(params, limits, pose, v, omega, obstacles, mask, shared, arena, memory,
                        None if memory is None else DT)


def test_none_is_exactly_the_identity_even_with_nan_obstacles():
    none = dataclasses.replace(BARRIER, kind='none')
    v, omega = np.array([0.1234, -0.3]), np.array([2.5, 0.0])
    obstacles = np.full((2, 3, 3), np.nan)
    out_v, out_omega, info = safe_command(none, LIMITS, np.zeros((2, 3)), v, omega, obstacles, True, True, ARENA)
    assert np.array_equal(out_v, v) and np.array_equal(out_omega, omega)
    assert not info.braked.any() and not info.modified.any() and np.all(info.robot_barrier == np.inf)


def test_nothing_near_leaves_the_command_alone():
    v, omega, info = filtered(0.12, 1.5, [point(0.25, 0.0)], mask=[False])
    assert (v, omega) == (0.12, 1.5)
    assert info.active == 0 and not info.modified and not info.braked


def test_one_condition_ahead_limits_the_speed_only():
    # Obstacle point 0.087 m ahead of the controlled point: h = 0.02, u_x <= 0.1.
    v, omega, info = filtered(0.12, 1.0, [point(0.107, 0.0)])
    assert v == pytest.approx(0.1) and omega == pytest.approx(1.0)
    assert info.active == 1 and info.modified and info.robot_barrier == pytest.approx(0.02)


def test_one_oblique_condition_is_a_projection_that_steers_away():
    # The obstacle 45 degrees to the left of the point: u . (c, c) <= 0.1; nominal u = (0.2, 0).
    v, omega, _ = filtered(0.2, 0.0, [point(0.02 + 0.087 * C, 0.087 * C)])
    excess = 0.2 * C - 0.1
    assert v == pytest.approx(0.2 - excess * C)
    assert omega == pytest.approx(-excess * C / 0.02)  # turns right, away from it
    assert omega < 0


def test_two_conditions_meet_in_their_corner():
    left = point(0.02 + 0.087 * C, 0.087 * C)
    right = point(0.02 + 0.087 * C, -0.087 * C)
    v, omega, info = filtered(0.2, 0.0, [left, right])
    # c u_x + c u_y = 0.1 and c u_x - c u_y = 0.1: u = (0.1 / c, 0).
    assert v == pytest.approx(0.1 / C) and omega == pytest.approx(0.0, abs=1e-12)
    assert info.active == 2


def test_no_feasible_command_brakes():
    # Already too close ahead and behind (h = -0.01 each): u_x <= -0.05 and u_x >= 0.05.
    v, omega, info = filtered(0.05, 2.0, [point(0.02 + 0.057, 0.0), point(0.02 - 0.057, 0.0)])
    assert (v, omega) == (0.0, 0.0)
    assert info.braked
    assert info.robot_barrier == pytest.approx(-0.01)


def test_inside_an_unsafe_set_it_backs_away_but_never_faster_than_nominal():
    # Only the obstacle ahead, 0.01 too close: u_x <= -0.05; the nominal speed is 0.03.
    v, omega, info = filtered(0.03, 0.0, [point(0.02 + 0.057, 0.0)])
    assert v == pytest.approx(-0.03) and omega == pytest.approx(0.0, abs=1e-12)
    assert not info.braked


def test_a_shared_robot_takes_half_of_the_pair():
    # Another robot 0.184 m ahead facing us: its controlled point is at 0.164, ours at 0.02: distance
    # 0.144, h = 0.02, and we take half: u_x <= 0.05. The same h from an obstacle point: u_x <= 0.1.
    v_shared, _, info = filtered(0.12, 0.0, [point(0.184, 0.0, math.pi)], shared=True)
    assert v_shared == pytest.approx(0.05)
    assert info.robot_barrier == pytest.approx(0.02)
    v_alone, _, _ = filtered(0.12, 0.0, [point(0.107, 0.0)], shared=False)
    assert v_alone == pytest.approx(0.1)
    # The other's heading matters: facing away, its point is 0.204 away (h = 0.06, u_x <= 0.15).
    v_away, _, _ = filtered(0.12, 0.0, [point(0.184, 0.0, 0.0)], shared=True)
    assert v_away == pytest.approx(0.12)


def test_pairs_are_symmetric_both_robots_get_the_same_barrier():
    a = np.array([0.5, 0.5, 0.3])
    b = np.array([0.62, 0.55, 2.0])
    from iocs_agent.sensing import nearby_robots
    nearby, mask = nearby_robots(np.stack([a, b]), 0.3)
    _, _, info = safe_command(BARRIER, None, np.stack([a, b]), np.zeros(2), np.zeros(2), nearby, mask, True, None)
    assert info.robot_barrier[0] == pytest.approx(info.robot_barrier[1], abs=1e-15)


@pytest.mark.parametrize('heading', [math.pi, 0.75 * math.pi])
def test_centre_walls_limit_the_speed_towards_the_wall(heading):
    # Centre 0.062 m from the left wall: h = 0.062 - 0.037 - 0.005 = 0.02: the centre may approach
    # the wall at 0.1 m/s, i.e. v <= 0.1 / |cos heading|.
    pose = np.array([0.062, 0.6, heading])
    v, omega, info = filtered(0.2, 1.0, np.zeros((0, 3)), pose=pose)
    assert v == pytest.approx(0.1 / abs(math.cos(heading)))
    assert omega == pytest.approx(1.0)
    assert info.wall_barrier == pytest.approx(0.02)
    along, _, _ = filtered(0.2, 1.0, np.zeros((0, 3)), pose=np.array([0.062, 0.6, math.pi / 2]))
    assert along == pytest.approx(0.2)  # parallel to the wall: nothing to limit


def test_point_walls_steer_along_the_wall():
    params = dataclasses.replace(BARRIER, walls='point')
    # Heading +y along the left wall, centre 0.082 m from it: the point is too, h = 0.082 - 0.062
    # = 0.02; turning left (towards the wall) moves the point at l omega towards it: l omega <= 0.1.
    pose = np.array([0.082, 0.6, math.pi / 2])
    v, omega, info = filtered(0.1, 10.0, np.zeros((0, 3)), pose=pose, params=params)
    assert v == pytest.approx(0.1) and omega == pytest.approx(0.1 / 0.02)
    assert info.wall_barrier == pytest.approx(0.02)


def test_walls_off_or_without_arena_do_nothing():
    pose = np.array([0.0, 0.0, math.pi])
    for params, arena in ((dataclasses.replace(BARRIER, walls='off'), ARENA), (BARRIER, None)):
        v, omega, info = filtered(0.2, 1.0, np.zeros((0, 3)), pose=pose, params=params, arena=arena)
        assert (v, omega) == (0.2, 1.0) and info.wall_barrier == np.inf


def test_wheel_limits_are_applied_after_the_filter_and_keep_it_safe():
    # The filter keeps v = 0.1 but asks for a turn the wheels cannot do: the twist is scaled down.
    v, omega, _ = filtered(0.12, 8.0, [point(0.107, 0.0)], limits=LIMITS)
    left, right = twist_to_wheels(v, omega, LIMITS.axle_length)
    assert max(abs(left), abs(right)) == pytest.approx(LIMITS.max_wheel_speed)
    assert v / omega == pytest.approx(0.1 / 8.0)
    assert v <= 0.1


def test_right_hand_bias_breaks_a_head_on_tie():
    head_on = [point(0.184, 0.0, math.pi)]  # h = 0.02, straight ahead, facing us
    _, omega_plain, _ = filtered(0.12, 0.0, head_on, shared=True)
    assert omega_plain == pytest.approx(0.0, abs=1e-12)
    biased = dataclasses.replace(BARRIER, right_hand_bias=0.5)
    v, omega, _ = filtered(0.12, 0.0, head_on, shared=True, params=biased)
    # Cut 0.12 - 0.05 = 0.07; half of it to the right: u = (0.05, -0.035).
    assert v == pytest.approx(0.05) and omega == pytest.approx(-0.035 / 0.02)


def test_bad_obstacles_give_finite_commands():
    bad = [point(np.nan, 0.0), point(np.inf, 1.0), point(1e300, -1e300), point(0.1, 0.0, np.nan)]
    v, omega, info = filtered(0.1, 1.0, bad, shared=True)
    assert (v, omega) == (0.1, 1.0)  # none of them is usable: nothing sensed
    # A NaN heading of an obstacle point (not shared) is not used; the point still counts.
    v, _, _ = filtered(0.12, 0.0, [point(0.107, 0.0, np.nan)], shared=False)
    assert v == pytest.approx(0.1)
    # An obstacle right on the controlled point: pushed straight back, finite.
    v, omega, info = filtered(0.1, 1.0, [point(0.02, 0.0)])
    assert np.isfinite(v) and np.isfinite(omega) and v <= 0


def test_sensing_range_is_the_body_frame_distance():
    assert in_sensing_range(np.array([[0.3, 0.0], [0.3, 0.001], [np.nan, 0.0]]), 0.3).tolist() == [True, False, False]
    v, _, _ = filtered(0.12, 0.0, [point(0.107, 0.0)], params=dataclasses.replace(BARRIER, sensing_radius=0.2))
    assert v == pytest.approx(0.1)


def random_situations(count, seed):
    rng = np.random.default_rng(seed)
    pose = np.concatenate([rng.uniform(0.0, [1.6, 1.2], (count, 2)), rng.uniform(-4, 4, (count, 1))], axis=-1)
    obstacles = np.concatenate([rng.uniform(-0.25, 0.25, (count, 5, 2)), rng.uniform(-4, 4, (count, 5, 1))], axis=-1)
    mask = rng.random((count, 5)) < 0.6
    shared = rng.random((count, 5)) < 0.5
    v = rng.uniform(-0.13, 0.13, count)
    omega = rng.uniform(-5, 5, count)
    return pose, v, omega, obstacles, mask, shared


@pytest.mark.parametrize('walls', ['centre', 'point'])
def test_vectorised_equals_one_agent_at_a_time(walls):
    params = dataclasses.replace(BARRIER, walls=walls, right_hand_bias=0.3)
    pose, v, omega, obstacles, mask, shared = random_situations(200, 1)
    all_v, all_omega, info = safe_command(params, LIMITS, pose, v, omega, obstacles, mask, shared, ARENA)
    grid = safe_command(params, LIMITS, pose.reshape(10, 20, 3), v.reshape(10, 20), omega.reshape(10, 20),
                        obstacles.reshape(10, 20, 5, 3), mask.reshape(10, 20, 5), shared.reshape(10, 20, 5), ARENA)
    assert np.array_equal(grid[0].ravel(), all_v) and np.array_equal(grid[1].ravel(), all_omega)
    for k in range(200):
        one_v, one_omega, one_info = safe_command(params, LIMITS, pose[k], v[k], omega[k], obstacles[k], mask[k],
                                                  shared[k], ARENA)
        assert one_v == all_v[k] and one_omega == all_omega[k]
        assert one_info.braked == info.braked[k] and one_info.active == info.active[k]
    assert info.modified.sum() > 20 and info.braked.sum() > 0  # the cases are not all trivial


@pytest.mark.parametrize('walls', ['centre', 'point'])
def test_never_faster_than_nominal_and_safe_whenever_every_barrier_is_positive(walls):
    params = dataclasses.replace(BARRIER, walls=walls, right_hand_bias=0.5)
    pose, v, omega, obstacles, mask, shared = random_situations(3000, 2)
    ell = params.projection_distance
    for limits in (None, LIMITS):
        safe_v, safe_omega, info = safe_command(params, limits, pose, v, omega, obstacles, mask, shared, ARENA)
        assert np.all(np.isfinite(safe_v)) and np.all(np.isfinite(safe_omega))
        assert np.all(np.hypot(safe_v, ell * safe_omega) <= np.hypot(v, ell * omega) * (1 + 1e-12))
        safe = (info.robot_barrier >= 0) & (info.wall_barrier >= 0)
        assert safe.sum() > 500 and not info.braked[safe].any()
        # Every condition holds at the final command: recompute them one robot at a time.
        for k in np.flatnonzero(safe)[:300]:
            assert_conditions_hold(params, pose[k], safe_v[k], safe_omega[k], obstacles[k], mask[k], shared[k])


def assert_conditions_hold(params, pose, v, omega, obstacles, mask, shared):
    """Every barrier condition, recomputed from its definition, at the command (v, omega)."""
    ell, gain = params.projection_distance, params.gain
    u = np.array([v, ell * omega])
    own = np.array([ell, 0.0])
    for (x, y, eta), m, s in zip(obstacles, mask, shared, strict=True):
        if not m or math.hypot(x, y) > params.sensing_radius:
            continue
        other = np.array([x, y]) + (ell * np.array([math.cos(eta), math.sin(eta)]) if s else 0.0)
        keep = params.safe_distance if s else params.body_radius + ell + params.obstacle_radius + params.margin
        away = own - other
        h = np.linalg.norm(away) - keep
        assert away @ u / np.linalg.norm(away) >= -(0.5 if s else 1.0) * gain * h - 1e-10
    c, s_ = math.cos(pose[2]), math.sin(pose[2])
    if params.walls == 'point':
        px, py, keep = pose[0] + ell * c, pose[1] + ell * s_, params.body_radius + ell + params.wall_margin
        velocity = np.array([c * u[0] - s_ * u[1], s_ * u[0] + c * u[1]])
    else:
        px, py, keep = pose[0], pose[1], params.body_radius + params.wall_margin
        velocity = np.array([c * v, s_ * v])
    for h, rate in ((px - keep, velocity[0]), (ARENA.width - keep - px, -velocity[0]), (py - keep, velocity[1]),
                    (ARENA.height - keep - py, -velocity[1])):
        assert rate >= -gain * h - 1e-10


@pytest.mark.parametrize(('kwargs', 'field'), [
    ({'kind': 'cbf'}, 'kind'), ({'walls': 'soft'}, 'walls'), ({'body_radius': -0.01}, 'body_radius'),
    ({'margin': float('nan')}, 'margin'), ({'sensing_radius': 0.1}, 'sensing_radius'), ({'gain': 0.0}, 'gain'),
    ({'projection_distance': 0.0}, 'projection_distance'), ({'right_hand_bias': 1.5}, 'right_hand_bias'),
    ({'obstacle_radius': True}, 'obstacle_radius'), ({'wall_margin': '0.01'}, 'wall_margin'),
    ({'escape_after': -1.0}, 'escape_after'), ({'escape_for': 0.0}, 'escape_for'),
    ({'escape_speed': 0}, 'escape_speed'),
])
def test_params_are_validated(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SafetyParams(**kwargs)


def reference_projection(target, normals, bounds):
    """Brute force in plain Python: every candidate of a 2-D QP (the target, each line's projection,
    each corner), the closest one that satisfies every condition; None if none does."""
    tol = 1e-9
    candidates = [np.array(target, dtype=float)]
    for a, b in zip(normals, bounds, strict=True):
        candidates.append(target - (a @ target - b) / (a @ a) * a)
    for j in range(len(bounds)):
        for k in range(j + 1, len(bounds)):
            matrix = np.array([normals[j], normals[k]])
            if abs(np.linalg.det(matrix)) > 1e-9:
                candidates.append(np.linalg.solve(matrix, [bounds[j], bounds[k]]))
    feasible = [c for c in candidates if all(a @ c <= b + tol for a, b in zip(normals, bounds, strict=True))]
    return min(feasible, key=lambda c: np.sum((c - target) ** 2)) if feasible else None


def test_the_closed_form_is_the_qp_optimum():
    from iocs_agent.safety import _project
    rng = np.random.default_rng(7)
    count, k = 2000, 5
    angle = rng.uniform(-np.pi, np.pi, (count, k))
    normals = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * rng.uniform(0.2, 1.5, (count, k, 1))
    bounds = rng.uniform(-0.3, 1.0, (count, k))
    valid = rng.random((count, k)) < 0.8
    target = rng.uniform(-1.5, 1.5, (count, 2))
    ux, uy, feasible, changed = _project(target[:, 0], target[:, 1], normals[..., 0], normals[..., 1], bounds, valid)
    kinds = {'unchanged': 0, 'moved': 0, 'infeasible': 0}
    for i in range(count):
        ref = reference_projection(target[i], normals[i][valid[i]], bounds[i][valid[i]])
        if ref is None:
            assert not feasible[i]
            kinds['infeasible'] += 1
            continue
        assert feasible[i]
        assert [ux[i], uy[i]] == pytest.approx(ref, abs=1e-9)
        kinds['moved' if changed[i] else 'unchanged'] += 1
    assert min(kinds.values()) > 50, kinds  # every kind of case is exercised


# -- liveness: escapes ------------------------------------------------------------------------------

DT = 0.02
HEAD_ON = [point(0.164, 0.0, math.pi)]  # its controlled point 0.124 m ahead of ours: h = 0, facing us


def escape_run(steps, v=0.12, omega=0.0, obstacles=HEAD_ON, params=BARRIER):
    """The same situation for ``steps`` control steps; the commands and the memory after each."""
    memory = EscapeState.start()
    out = []
    for _ in range(steps):
        v_safe, omega_safe, info = filtered(v, omega, obstacles, shared=True, params=params, memory=memory)
        memory = info.escape
        out.append((float(v_safe), float(omega_safe), bool(info.escaping), memory))
    return out


def test_a_robot_held_still_escapes_along_the_tangent_first_right_then_left():
    after, duration = BARRIER.escape_steps(DT)
    assert (after, duration) == (50, 75)  # 1 s and 1.5 s of 0.02 s steps
    run = escape_run(after + duration + after + duration + 5)
    held = run[:after]
    assert all(v == pytest.approx(0.0, abs=1e-12) and omega == pytest.approx(0.0, abs=1e-12) and not e
               for v, omega, e, _ in held)  # the head-on tie: the stage holds the robot still
    assert run[after - 1][3].left == duration
    right = run[after:after + duration]
    # Along the tangent to the right of the robot ahead: the controlled point moves sideways at
    # escape_speed, which for v = 0 is a turn in place to the right; never towards the other robot.
    assert all(e and v == pytest.approx(0.0, abs=1e-12) and omega == pytest.approx(-BARRIER.escape_speed / 0.02)
               for v, omega, e, _ in right)
    again = run[after + duration:2 * after + duration]
    assert all(not e and abs(v) < 1e-12 for v, _, e, _ in again)  # the nominal back, held again
    left = run[2 * after + duration:2 * (after + duration)]
    assert all(e and omega == pytest.approx(BARRIER.escape_speed / 0.02) for _, omega, e, _ in left)
    assert not run[-1][2]


def test_no_memory_or_escape_after_zero_never_escapes_and_changes_nothing():
    plain = filtered(0.12, 0.0, HEAD_ON, shared=True)
    assert plain[2].escape is None and not plain[2].escaping
    off = dataclasses.replace(BARRIER, escape_after=0.0)
    run = escape_run(300, params=off)
    assert not any(e for _, _, e, _ in run)
    assert all((v, omega) == (float(plain[0]), float(plain[1])) for v, omega, _, _ in run)
    with pytest.raises(ValueError, match='dt'):
        safe_command(BARRIER, None, MIDDLE, 0.1, 0.0, np.zeros((0, 3)), [], [], ARENA, EscapeState.start())


def test_an_arriving_robot_or_one_that_still_moves_is_not_held():
    slow = escape_run(200, v=0.9 * ESCAPE_MIN_NOMINAL)  # the nominal itself nearly zero: arriving
    assert not any(e for _, _, e, _ in slow) and slow[-1][3].held == 0
    # Oblique: the stage removes part of the nominal, the rest still moves the robot.
    oblique = escape_run(200, v=0.12, omega=3.0)
    assert not any(e for _, _, e, _ in oblique) and np.hypot(oblique[-1][0], 0.02 * oblique[-1][1]) > 0.01


def test_escapes_keep_every_condition_and_change_only_escaping_robots():
    params = dataclasses.replace(BARRIER, walls='point', right_hand_bias=0.5)
    pose, v, omega, obstacles, mask, shared = random_situations(3000, 3)
    rng = np.random.default_rng(4)
    memory = EscapeState(np.zeros(3000, dtype=np.int64), rng.integers(0, 3, 3000), rng.choice([-1.0, 1.0], 3000))
    safe_v, safe_omega, info = safe_command(params, LIMITS, pose, v, omega, obstacles, mask, shared, ARENA, memory, DT)
    plain_v, plain_omega, _ = safe_command(params, LIMITS, pose, v, omega, obstacles, mask, shared, ARENA)
    escaping = info.escaping
    outside = (info.robot_barrier >= 0) & (info.wall_barrier >= 0)  # every bound >= 0
    arriving = np.hypot(v, 0.02 * omega) < ESCAPE_MIN_NOMINAL
    # Escapes run where one is under way and the robot is not arriving (the walls are always sensed).
    assert np.array_equal(escaping, (memory.left > 0) & ~arriving)
    assert (escaping & outside).sum() > 500 and (escaping & ~outside).sum() > 100
    # Outside every unsafe set: at escape_speed at most, every condition kept, wheel limits included.
    assert np.all(np.hypot(safe_v, 0.02 * safe_omega)[escaping & outside] <= params.escape_speed * (1 + 1e-12))
    for k in np.flatnonzero(escaping & outside)[:300]:
        assert_conditions_hold(params, pose[k], safe_v[k], safe_omega[k], obstacles[k], mask[k], shared[k])
    # Inside one: the conditions' demands, not scaled down (without wheel limits, which may scale any command).
    free_v, free_omega, _ = safe_command(params, None, pose, v, omega, obstacles, mask, shared, ARENA, memory, DT)
    for k in np.flatnonzero(escaping & ~outside & ~info.braked)[:300]:
        assert_conditions_hold(params, pose[k], free_v[k], free_omega[k], obstacles[k], mask[k], shared[k])
    # Everyone else gets exactly the plain filter's command, inside unsafe sets included.
    assert np.array_equal(safe_v[~escaping], plain_v[~escaping])
    assert np.array_equal(safe_omega[~escaping], plain_omega[~escaping])
    # An escape counts down while it runs and ends at once where it may not run; each end turns the side.
    running = memory.left > 0
    assert np.array_equal(info.escape.left, np.where(escaping, memory.left - 1, 0))
    ended = running & (~escaping | (memory.left == 1))
    assert np.array_equal(info.escape.side, np.where(ended, -memory.side, memory.side))
    # One robot at a time gives the same commands and memory as the whole batch.
    for k in range(0, 3000, 97):
        one = safe_command(params, LIMITS, pose[k], v[k], omega[k], obstacles[k], mask[k], shared[k], ARENA,
                           EscapeState(memory.held[k], memory.left[k], memory.side[k]), DT)
        assert one[0] == safe_v[k] and one[1] == safe_omega[k]
        assert (one[2].escape.held, one[2].escape.left, one[2].escape.side) == (
            info.escape.held[k], info.escape.left[k], info.escape.side[k])


def test_a_braked_robot_or_one_inside_an_unsafe_set_is_not_held():
    # Inside the safe distance (h = -8 mm) and facing the other robot: the filter backs the robot out at
    # 17 % of the nominal's speed: it moves, it is not held.
    inside = escape_run(200, obstacles=[point(0.156, 0.0, math.pi)])
    assert not any(e for _, _, e, _ in inside) and inside[-1][3].held == 0
    assert all(v < 0 for v, _, _, _ in inside)
    # No feasible command at all (boxed in between two robots inside the safe distance): braked, not held.
    boxed = [point(0.156, 0.0, math.pi), point(-0.116, 0.0, 0.0)]
    braked = escape_run(200, obstacles=boxed)
    assert all(v == 0 and omega == 0 and not e for v, omega, e, _ in braked) and braked[-1][3].held == 0


def test_an_escape_ends_when_the_robot_arrives():
    after, _ = BARRIER.escape_steps(DT)
    memory = EscapeState.start()
    for _ in range(after):
        memory = filtered(0.12, 0.0, HEAD_ON, shared=True, memory=memory)[2].escape
    assert memory.left > 0
    v, omega, info = filtered(0.5 * ESCAPE_MIN_NOMINAL, 0.0, HEAD_ON, shared=True, memory=memory)
    assert not info.escaping and info.escape.left == 0 and info.escape.side == -1.0
