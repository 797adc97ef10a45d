import math

import numpy as np
import pytest

from iocs_agent.geometry import bearing, quaternion_to_yaw, rotate, unit_vector, wrap_angle, yaw_to_quaternion
from iocs_agent.units import m_to_px, px_to_m


@pytest.mark.parametrize(('angle', 'wrapped'), [
    (0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi), (1.5 * math.pi, -0.5 * math.pi),
    (-1.5 * math.pi, 0.5 * math.pi), (7 * math.pi, -math.pi), (0.3 + 4 * math.pi, 0.3),
])
def test_wrap_angle_is_in_minus_pi_to_pi(angle, wrapped):
    assert wrap_angle(angle) == pytest.approx(wrapped, abs=1e-12)


def test_rotate_is_counter_clockwise():
    assert rotate(math.pi / 2, [1.0, 0.0]) == pytest.approx([0.0, 1.0], abs=1e-15)
    assert rotate(-math.pi / 2, [1.0, 0.0]) == pytest.approx([0.0, -1.0], abs=1e-15)
    assert rotate(math.pi, [1.0, 2.0]) == pytest.approx([-1.0, -2.0], abs=1e-15)


def test_rotate_broadcasts_angles_over_vectors():
    angles = np.array([0.0, math.pi / 2])
    vectors = np.array([[1.0, 0.0], [1.0, 0.0]])
    assert rotate(angles, vectors) == pytest.approx(np.array([[1.0, 0.0], [0.0, 1.0]]), abs=1e-15)
    assert rotate(angles[:, None], vectors[None]).shape == (2, 2, 2)


def test_rotation_inverse_and_bearing():
    v = np.array([0.3, -1.2])
    assert rotate(-0.7, rotate(0.7, v)) == pytest.approx(v)
    assert bearing(rotate(0.4, [2.0, 0.0])) == pytest.approx(0.4)
    assert bearing([0.0, 0.0]) == 0.0
    assert unit_vector(math.pi / 2) == pytest.approx([0.0, 1.0], abs=1e-15)


@pytest.mark.parametrize('yaw', [0.0, 0.5, -2.0, math.pi - 1e-9, -math.pi + 1e-9])
def test_quaternion_round_trip(yaw):
    assert quaternion_to_yaw(*yaw_to_quaternion(yaw)) == pytest.approx(yaw, abs=1e-12)


def test_quaternion_of_unwrapped_yaw_gives_the_wrapped_yaw():
    assert quaternion_to_yaw(*yaw_to_quaternion(2 * math.pi + 0.25)) == pytest.approx(0.25, abs=1e-12)


def test_pixel_metre_conversion():
    assert px_to_m(640, 0.0025) == pytest.approx(1.6)
    assert m_to_px(px_to_m([320.0, 240.0], 0.0025), 0.0025) == pytest.approx([320.0, 240.0])
