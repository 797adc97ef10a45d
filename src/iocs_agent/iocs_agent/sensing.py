"""What a robot senses of the robots near it: the one function behind every pose source's nearby topic.

Pure numpy, no ROS. The simulator node, the vision node and the emulated fleet know every pose; each
publishes, per agent, the other robots within the sensing radius in that agent's body frame (as a
range-and-bearing sensor would, plus the relative heading that a pose source knows), and the batch
simulator calls the same function, so that the distributed system and the batch see the same thing.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from iocs_agent.law import relative_measurements
from iocs_agent.safety import in_sensing_range

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


def other_robots(num_agents: int) -> IntArray:
    """Index table (N, N-1): row i lists every agent but i, in increasing order."""
    index = np.arange(num_agents)
    return np.array([np.delete(index, i) for i in range(num_agents)], dtype=np.intp).reshape(num_agents,
                                                                                            max(num_agents - 1, 0))


def nearby_robots(poses: ArrayLike, sensing_radius: float) -> tuple[FloatArray, BoolArray]:
    """The other robots as each robot senses them.

    Args:
        poses: every robot's pose in the world frame (S, N, 3) [m, m, rad].
        sensing_radius: robots whose centres are farther than this are not sensed [m].

    Returns:
        ``(nearby, mask)``: for robot i, slot k is robot ``other_robots(N)[i, k]`` (every index but
        i, in order): its centre in i's body frame and its heading relative to i's,
        ``(x [m], y [m], wrap(theta_j - theta_i) [rad])`` (S, N, N-1, 3), and whether it is within
        range (S, N, N-1). A pose source publishes the slots in range (for agent i with
        ``mask[..., i, :]``), in this order.
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim < 2 or poses.shape[-1] != 3:
        raise ValueError(f'poses must be (..., N, 3), got {poses.shape}')
    others = other_robots(poses.shape[-2])
    z, eta = relative_measurements(poses, np.take(poses, others, axis=-2))
    nearby = np.concatenate((z, eta[..., None]), axis=-1)
    return nearby, in_sensing_range(z, sensing_radius)


def nearby_robots_of(poses: ArrayLike, agent: int, sensing_radius: float) -> tuple[FloatArray, BoolArray]:
    """Row ``agent`` of :func:`nearby_robots` alone, (N-1, 3) and (N-1,), for a pose source that
    publishes one robot's sensing when that robot's pose arrives (O(N) instead of O(N^2))."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[-1] != 3:
        raise ValueError(f'poses must be (N, 3), got {poses.shape}')
    if not 0 <= agent < len(poses):
        raise ValueError(f'agent {agent} is not one of the {len(poses)} robots')
    z, eta = relative_measurements(poses[agent], np.delete(poses, agent, axis=0))
    return np.concatenate((z, eta[..., None]), axis=-1), in_sensing_range(z, sensing_radius)
