import math

import pytest

from epuck_bridge.kinematics import EpuckGeometry, max_steps_per_second, odometry, steps_to_twist, twist_to_steps

EPUCK = EpuckGeometry()


def test_units_are_metres_not_centimetres():
    # 7764 steps per metre: 0.1 m/s is about 776 steps/s (the common ROS driver sends 25).
    assert EPUCK.steps_per_metre == pytest.approx(1000 / (math.pi * 0.041))
    assert twist_to_steps(0.1, 0.0, EPUCK) == (776, 776)
    assert twist_to_steps(0.0, 1.0, EPUCK) == (-206, 206)  # 0.0265 m per wheel per rad


def test_saturation_keeps_the_turn_radius():
    left, right = twist_to_steps(1.0, 4.0, EPUCK)
    assert max(abs(left), abs(right)) == 1000
    v, omega = steps_to_twist(left, right, EPUCK)
    assert v / omega == pytest.approx(1.0 / 4.0, rel=0.01)


def test_round_trip_and_odometry():
    v, omega = steps_to_twist(*twist_to_steps(0.05, 0.5, EPUCK), EPUCK)
    assert (v, omega) == pytest.approx((0.05, 0.5), abs=2e-3)
    pose = odometry([0.0, 0.0, 0.0], 7764, 7764, EPUCK)  # both wheels one metre
    assert pose == pytest.approx([1.0, 0.0, 0.0], abs=1e-3)
    spin = odometry([0.0, 0.0, 0.0], -1000, 1000, EPUCK)  # one wheel turn each, opposite
    assert spin[2] == pytest.approx(2 * math.pi * 0.041 / 0.053)


def test_bad_inputs():
    with pytest.raises(ValueError, match='finite'):
        twist_to_steps(float('nan'), 0.0, EPUCK)
    with pytest.raises(ValueError, match='wheel_diameter'):
        EpuckGeometry(wheel_diameter=0.0)


def test_one_table_of_generation_limits():
    assert max_steps_per_second('epuck1') == 1000 and max_steps_per_second('epuck2') == 1100
    assert EpuckGeometry.of('epuck2', axle_length=0.052) == EpuckGeometry(axle_length=0.052, max_steps_per_second=1100)
    assert twist_to_steps(1.0, 0.0, EpuckGeometry.of('epuck2')) == (1100, 1100)
    with pytest.raises(ValueError, match='epuck1, epuck2'):
        max_steps_per_second('epuck3')
