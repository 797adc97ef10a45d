"""Planar geometry conventions shared by every package (REP 103: x forward, y left, CCW yaw).

All functions broadcast over leading axes: angles have shape ``(...)`` and vectors ``(..., 2)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


_TWO_PI = 2.0 * np.pi


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap an angle [rad] to [-pi, pi) (up to rounding at the ends)."""
    angle = np.asarray(angle, dtype=float)
    # floor is several times faster than np.mod on arrays, and gives the same values here.
    return angle - _TWO_PI * np.floor((angle + np.pi) * (1.0 / _TWO_PI))


def rotate(angle: ArrayLike, vector: ArrayLike) -> FloatArray:
    """Rotate ``vector`` (..., 2) counter-clockwise by ``angle`` [rad] (...): ``R(angle) @ vector``."""
    angle = np.asarray(angle, dtype=float)
    return rotate_by(np.cos(angle), np.sin(angle), vector)


def rotate_by(cos: FloatArray, sin: FloatArray, vector: ArrayLike) -> FloatArray:
    """:func:`rotate` with the angle's cosine and sine given (reuse them when rotating often)."""
    vector = np.asarray(vector, dtype=float)
    if vector.shape[-1:] != (2,):
        raise ValueError(f'rotate: vectors must be (..., 2), got shape {vector.shape}')
    x, y = vector[..., 0], vector[..., 1]
    out = np.empty(np.broadcast(cos, x).shape + (2,))  # np.broadcast_shapes is Python: half the time of a small call
    np.multiply(cos, x, out=out[..., 0])
    out[..., 0] -= sin * y
    np.multiply(sin, x, out=out[..., 1])
    out[..., 1] += cos * y
    return out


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
