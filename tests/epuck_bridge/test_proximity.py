"""IR proximity readings to obstacle points in the body frame, and the emulator's inverse."""

import math

import numpy as np
import pytest

from epuck_bridge import proximity as px


def test_nothing_seen_gives_no_points():
    points, angles = px.obstacle_points([0, 5, 100, 157, -3, 0, 0, 0])
    assert points.shape == (0, 2) and angles.shape == (0,)


def test_a_reading_becomes_a_point_on_the_sensors_axis():
    raw = [0] * 8
    raw[0] = 1465.73  # the table's 10 mm
    raw[5] = 4095  # contact, on the left
    points, angles = px.obstacle_points(raw)
    assert angles == pytest.approx(np.radians([-15.0, 90.0]))
    assert points[0] == pytest.approx(0.045 * np.array([math.cos(math.radians(-15)), math.sin(math.radians(-15))]))
    assert points[1] == pytest.approx([0.0, 0.035], abs=1e-12)  # on the body, left (REP 103: +y)
    assert px.reading_to_distance(raw)[0] == pytest.approx(0.010)


def test_distances_between_table_entries_are_interpolated_and_readings_saturate():
    d = px.reading_to_distance([383.84, (601.46 + 383.84) / 2, 5000, 158.03, 0, 0, 0, 0])
    assert d[:4] == pytest.approx([0.020, 0.0175, 0.0, 0.040])
    assert np.isnan(d[4:]).all()


def test_reading_and_distance_are_inverse_within_range():
    distance = np.array([0.0, 0.003, 0.01, 0.017, 0.025, 0.035, 0.04, 0.05])
    back = px.reading_to_distance(px.distance_to_reading(distance))
    assert back[:7] == pytest.approx(distance[:7], abs=2e-4)
    assert np.isnan(back[7])  # beyond the useful range: nothing
    assert px.distance_to_reading(np.full(8, math.inf)).tolist() == [0] * 8


def test_a_disc_ahead_is_seen_by_the_front_sensors_only():
    pose = (1.0, 2.0, math.pi / 2)  # facing +y in the world
    other = np.array([[1.0, 2.0 + 0.035 + 0.01 + 0.037, 0.037]])  # a robot 1 cm ahead of the front
    d = px.sensor_distances(pose, other)
    assert d[0] == pytest.approx(d[7]) and 0.01 < d[0] < 0.016  # ps0 and ps7 look 15 degrees off the axis
    assert np.isinf(d[[2, 3, 4, 5]]).all()  # the sides and the back see nothing
    raw = px.readings_from_discs(pose, other)
    points, angles = px.obstacle_points(raw)
    assert set(np.round(np.degrees(angles)).astype(int)) <= {-45, -15, 15, 45}
    assert (points[:, 0] > 0.04).all()  # in front, in the body frame


def test_a_sensor_inside_an_obstacle_reads_contact():
    assert px.sensor_distances((0.0, 0.0, 0.0), np.array([[0.04, 0.0, 0.02]]))[[0, 7]] == pytest.approx([0.0, 0.0])


def test_bad_readings_are_refused():
    with pytest.raises(ValueError, match='8 proximity readings'):
        px.obstacle_points([1, 2, 3])
    with pytest.raises(ValueError, match='finite'):
        px.reading_to_distance([math.nan] * 8)
