"""Unicycle kinematics: exact integration, wheel speeds and their saturation.

Poses are arrays ``(..., 3)`` of ``(x [m], y [m], heading [rad])`` in the world frame; headings are
not wrapped. Twists are ``v`` [m/s] forward and ``omega`` [rad/s] counter-clockwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Below this |omega * dt| the arc is integrated with its series expansion (avoids 0/0).
_SMALL_TURN = 1e-9


def integrate_unicycle(pose: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: float) -> FloatArray:
    """Pose after driving ``(v, omega)``, held constant, for ``dt`` [s]: exact arc, no wrap."""
    pose = np.asarray(pose, dtype=float)
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    theta = pose[..., 2]
    turn = omega * dt
    straight = np.abs(turn) < _SMALL_TURN
    safe_turn = np.where(straight, 1.0, turn)
    # Chord of the arc: length v*dt*sinc(turn/2), direction theta + turn/2.
    chord = np.where(straight, v * dt, v * dt * np.sin(0.5 * safe_turn) / (0.5 * safe_turn))
    mid = theta + 0.5 * turn
    out = np.empty(np.broadcast_shapes(pose.shape, v.shape + (3,), omega.shape + (3,)))
    out[..., 0] = pose[..., 0] + chord * np.cos(mid)
    out[..., 1] = pose[..., 1] + chord * np.sin(mid)
    out[..., 2] = theta + turn
    return out


@dataclass(frozen=True)
class WheelLimits:
    """A differential-drive robot's wheel geometry and speed limit.

    Attributes:
        axle_length: distance between the wheels' contact points [m].
        max_wheel_speed: largest ground speed of one wheel [m/s].
    """

    axle_length: float
    max_wheel_speed: float

    def __post_init__(self) -> None:
        for name in ('axle_length', 'max_wheel_speed'):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be a positive finite number, got {value!r}')


def separate_bodies(positions: ArrayLike, radius: float, iterations: int = 4) -> FloatArray:
    """Positions (..., N, 2) [m] moved apart so that discs of ``radius`` [m] do not overlap.

    Every overlapping pair is pushed apart along the line of its centres, each disc by half the
    overlap (no friction, no momentum: the kinematic robots just cannot pass through each other).
    A few passes settle contacts of three or more; coincident centres separate along +x / -x.
    """
    if not np.isfinite(radius) or radius < 0.0:
        raise ValueError(f'radius must be a non-negative finite number, got {radius!r}')
    out = np.array(positions, dtype=float)
    n = out.shape[-2] if out.ndim >= 2 else 0
    if out.ndim < 2 or out.shape[-1] != 2:
        raise ValueError(f'positions must be (..., N, 2), got {out.shape}')
    if radius == 0.0 or n < 2:
        return out
    first, second = np.triu_indices(n, 1)
    incidence = np.zeros((n, len(first)))  # +1 moves the second disc of a pair, -1 the first
    incidence[second, np.arange(len(first))] = 1.0
    incidence[first, np.arange(len(first))] = -1.0
    for _ in range(iterations):
        gap = out[..., second, :] - out[..., first, :]
        distance = np.hypot(gap[..., 0], gap[..., 1])
        overlap = 2.0 * radius - distance
        if not np.any(overlap > 1e-12):
            break
        direction = np.where((distance > 1e-12)[..., None], gap / np.maximum(distance, 1e-12)[..., None],
                             np.array([1.0, 0.0]))
        push = 0.5 * np.maximum(overlap, 0.0)[..., None] * direction
        out += np.einsum('np,...pc->...nc', incidence, push)
    return out


def twist_to_wheels(v: ArrayLike, omega: ArrayLike, axle_length: float) -> tuple[FloatArray, FloatArray]:
    """Left and right wheel ground speeds [m/s] of a twist."""
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    half = 0.5 * axle_length * omega
    return v - half, v + half


def wheels_to_twist(left: ArrayLike, right: ArrayLike, axle_length: float) -> tuple[FloatArray, FloatArray]:
    """Twist ``(v [m/s], omega [rad/s])`` of left and right wheel ground speeds [m/s]."""
    left = np.asarray(left, dtype=float)
    right = np.asarray(right, dtype=float)
    return 0.5 * (left + right), (right - left) / axle_length


def saturate_twist(v: ArrayLike, omega: ArrayLike, limits: WheelLimits) -> tuple[FloatArray, FloatArray]:
    """Scale a twist so that neither wheel exceeds its limit, keeping the turn radius v/omega."""
    left, right = twist_to_wheels(v, omega, limits.axle_length)
    peak = np.maximum(np.abs(left), np.abs(right))
    scale = np.where(peak > limits.max_wheel_speed, limits.max_wheel_speed / np.maximum(peak, 1e-300), 1.0)
    return np.asarray(v, dtype=float) * scale, np.asarray(omega, dtype=float) * scale
