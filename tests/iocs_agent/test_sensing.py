"""What each robot senses of the others (the nearby topic), against values worked out by hand."""

import math

import numpy as np
import pytest

from iocs_agent.sensing import nearby_robots, nearby_robots_of, other_robots


def test_other_robots_lists_everyone_but_the_owner_in_order():
    assert other_robots(4).tolist() == [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]
    assert other_robots(1).shape == (1, 0)


def test_nearby_robots_in_each_body_frame_with_relative_heading():
    poses = np.array([
        [1.0, 1.0, math.pi / 2],  # facing +y
        [1.0, 1.2, 0.0],  # 0.2 m ahead of robot 0
        [0.5, 1.0, math.pi],  # 0.5 m to robot 0's left
    ])
    nearby, mask = nearby_robots(poses, 0.3)
    assert nearby.shape == (3, 2, 3) and mask.shape == (3, 2)
    # Robot 0 sees robot 1 straight ahead (heading -pi/2 relative to its own) and robot 2 on its left.
    assert nearby[0, 0] == pytest.approx([0.2, 0.0, -math.pi / 2], abs=1e-15)
    assert nearby[0, 1] == pytest.approx([0.0, 0.5, math.pi / 2], abs=1e-15)
    # Robot 1 (facing +x) sees robot 0 0.2 m behind it, robot 2 behind-right.
    assert nearby[1, 0] == pytest.approx([0.0, -0.2, math.pi / 2], abs=1e-15)
    assert nearby[1, 1, :2] == pytest.approx([-0.5, -0.2], abs=1e-15)
    assert nearby[1, 1, 2] == pytest.approx(-math.pi)  # wrapped to [-pi, pi)
    assert mask.tolist() == [[True, False], [True, False], [False, False]]


def test_the_range_is_inclusive_and_nan_is_never_in_range():
    poses = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    _, mask = nearby_robots(poses, 0.25)
    assert mask[0].tolist() == [True, False]


def test_nearby_robots_broadcasts_over_rounds():
    rng = np.random.default_rng(3)
    poses = np.concatenate([rng.uniform(0, 1, (5, 4, 2)), rng.uniform(-4, 4, (5, 4, 1))], axis=-1)
    nearby, mask = nearby_robots(poses, 0.5)
    for r in range(5):
        one, one_mask = nearby_robots(poses[r], 0.5)
        assert np.array_equal(one, nearby[r]) and np.array_equal(one_mask, mask[r])
    with pytest.raises(ValueError, match='poses'):
        nearby_robots(np.zeros((4, 2)), 0.5)


def test_one_robots_row_is_exactly_that_row_of_everyones():
    rng = np.random.default_rng(5)
    poses = np.concatenate([rng.uniform(0, 1, (7, 2)), rng.uniform(-4, 4, (7, 1))], axis=-1)
    nearby, mask = nearby_robots(poses, 0.4)
    for i in range(7):
        row, row_mask = nearby_robots_of(poses, i, 0.4)
        assert np.array_equal(row, nearby[i]) and np.array_equal(row_mask, mask[i])
    with pytest.raises(ValueError, match='agent 7'):
        nearby_robots_of(poses, 7, 0.4)
    with pytest.raises(ValueError, match='poses'):
        nearby_robots_of(poses[None], 0, 0.4)
