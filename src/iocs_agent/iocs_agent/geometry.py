"""Planar geometry conventions shared by every package (REP 103: x forward, y left, CCW yaw).

All functions broadcast over leading axes: angles have shape ``(...)`` and vectors ``(..., 2)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap an angle [rad] to [-pi, pi)."""
    return np.mod(np.asarray(angle, dtype=float) + np.pi, 2.0 * np.pi) - np.pi


def rotate(angle: ArrayLike, vector: ArrayLike) -> FloatArray:
    """Rotate ``vector`` (..., 2) counter-clockwise by ``angle`` [rad] (...): ``R(angle) @ vector``."""
    angle = np.asarray(angle, dtype=float)
    vector = np.asarray(vector, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    x, y = vector[..., 0], vector[..., 1]
    return np.stack((c * x - s * y, s * x + c * y), axis=-1)


def unit_vector(angle: ArrayLike) -> FloatArray:
    """The unit vector ``(cos a, sin a)`` (..., 2) of heading ``angle`` [rad]."""
    angle = np.asarray(angle, dtype=float)
    return np.stack((np.cos(angle), np.sin(angle)), axis=-1)


def bearing(vector: ArrayLike) -> FloatArray:
    """Direction [rad] of ``vector`` (..., 2); ``bearing((0, 0)) == 0``."""
    vector = np.asarray(vector, dtype=float)
    return np.arctan2(vector[..., 1], vector[..., 0])


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` [rad] about +z."""
    half = 0.5 * float(yaw)
    return 0.0, 0.0, float(np.sin(half)), float(np.cos(half))


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] in [-pi, pi] of a quaternion; roll and pitch are ignored."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
