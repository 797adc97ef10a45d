import math

import numpy as np
import pytest

from iocs_agent.kinematics import (
    WheelLimits,
    integrate_unicycle,
    saturate_twist,
    separate_bodies,
    twist_to_wheels,
    wheels_to_twist,
)

EPUCK = WheelLimits(axle_length=0.053, max_wheel_speed=0.1288)


def test_straight_line():
    assert integrate_unicycle([1.0, 2.0, math.pi / 2], 0.5, 0.0, 2.0) == pytest.approx([1.0, 3.0, math.pi / 2])


def test_turn_on_the_spot():
    assert integrate_unicycle([0.0, 0.0, 0.0], 0.0, 1.0, 0.5) == pytest.approx([0.0, 0.0, 0.5])


def test_arc_lies_on_the_circle_of_radius_v_over_omega():
    v, omega, dt = 0.2, 2.0, 0.3
    x, y, th = integrate_unicycle([0.0, 0.0, 0.0], v, omega, dt)
    radius = v / omega  # centre at (0, radius) for a left turn from the origin heading +x
    assert x == pytest.approx(radius * math.sin(omega * dt))
    assert y == pytest.approx(radius * (1 - math.cos(omega * dt)))
    assert th == pytest.approx(omega * dt)


def test_arc_matches_many_small_euler_steps():
    pose = np.array([0.1, -0.2, 0.7])
    fine = pose.copy()
    for _ in range(100_000):
        fine = fine + 1e-6 * np.array([0.3 * math.cos(fine[2]), 0.3 * math.sin(fine[2]), -4.0])
    assert integrate_unicycle(pose, 0.3, -4.0, 0.1) == pytest.approx(fine, abs=1e-6)


def test_headings_are_not_wrapped():
    assert integrate_unicycle([0.0, 0.0, 3.0], 0.0, 10.0, 1.0)[2] == pytest.approx(13.0)


def test_wheel_round_trip():
    left, right = twist_to_wheels(0.1, 2.0, 0.053)
    assert (left, right) == pytest.approx((0.1 - 0.053, 0.1 + 0.053))
    assert wheels_to_twist(left, right, 0.053) == pytest.approx((0.1, 2.0))


@pytest.mark.parametrize(('v', 'omega'), [(1.0, 0.0), (0.5, 20.0), (-2.0, -3.0), (0.0, 50.0)])
def test_saturation_keeps_the_turn_radius_and_the_limit(v, omega):
    sv, somega = saturate_twist(v, omega, EPUCK)
    left, right = twist_to_wheels(sv, somega, EPUCK.axle_length)
    assert max(abs(left), abs(right)) == pytest.approx(EPUCK.max_wheel_speed)
    assert sv * omega == pytest.approx(somega * v)  # same direction and v/omega
    assert np.sign(sv) == np.sign(v) and np.sign(somega) == np.sign(omega)


def test_saturation_leaves_feasible_twists_alone():
    assert saturate_twist(0.05, 1.0, EPUCK) == pytest.approx((0.05, 1.0))


def test_epuck_limits_in_si():
    # 1000 steps/s of a 41 mm wheel with 1000 steps per turn: 0.1288 m/s, not 12.88 (cm) or 128.8 (mm).
    assert math.pi * 0.041 == pytest.approx(EPUCK.max_wheel_speed, rel=1e-3)
    assert saturate_twist(0.0, 100.0, EPUCK)[1] == pytest.approx(2 * 0.1288 / 0.053)


def test_wheel_limits_validate():
    with pytest.raises(ValueError, match='axle_length'):
        WheelLimits(axle_length=0.0, max_wheel_speed=1.0)
    with pytest.raises(ValueError, match='max_wheel_speed'):
        WheelLimits(axle_length=0.05, max_wheel_speed=float('nan'))


def test_separate_bodies_pushes_overlapping_discs_apart_symmetrically():
    out = separate_bodies([[0.0, 0.0], [0.05, 0.0], [1.0, 1.0]], radius=0.037)
    assert out[0] == pytest.approx([-0.012, 0.0]) and out[1] == pytest.approx([0.062, 0.0])
    assert out[2] == pytest.approx([1.0, 1.0])  # not touching: unchanged


def test_separate_bodies_settles_a_crowd_and_keeps_its_centre():
    rng = np.random.default_rng(4)
    crowd = rng.uniform(0.0, 0.05, size=(50, 6, 2))  # six e-pucks dropped on a 5 cm square
    out = separate_bodies(crowd, radius=0.037, iterations=60)
    gaps = pair_gaps(out)
    assert gaps.min() >= 2 * 0.037 - 1e-3
    assert out.mean(axis=1) == pytest.approx(crowd.mean(axis=1))  # pushes are equal and opposite


def test_separate_bodies_splits_coincident_discs_and_refuses_bad_input():
    out = separate_bodies(np.zeros((2, 2)), radius=0.037)
    assert out.tolist() == [[-0.037, 0.0], [0.037, 0.0]]
    assert separate_bodies([[0.0, 0.0], [0.01, 0.0]], radius=0.0).tolist() == [[0.0, 0.0], [0.01, 0.0]]
    with pytest.raises(ValueError, match='radius'):
        separate_bodies(np.zeros((2, 2)), radius=-1.0)
    with pytest.raises(ValueError, match=r'\(\.\.\., N, 2\)'):
        separate_bodies(np.zeros((2, 3)), radius=0.037)


def pair_gaps(positions):
    """Distances (..., pairs) between every pair of robots of positions (..., N, 2)."""
    first, second = np.triu_indices(positions.shape[-2], 1)
    return np.linalg.norm(positions[..., first, :] - positions[..., second, :], axis=-1)
