"""Deadlock detection: no progress for a while, robots nearly still, not converged (pure numpy, online).

Barrier methods can stop robots that face each other, and a formation can park just outside its
convergence box. The detector is fed tick by tick (by the batch simulator, the run monitor and bag
analysis) with each robot's position and its distance from its desired position; it keeps O(1)
state per robot, so it broadcasts over leading axes ``S`` like the control law.

A run is *stalled* at tick k when, for the last ``window`` seconds, (1) the worst position error
has not dropped by more than ``progress`` below the best it had reached before, and (2) no robot
has moved more than ``still`` from where it was at the start of that stretch. A stall that lasts to
the end of a run that did not converge is a *deadlock*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class LivenessParams:
    """Thresholds of the detector.

    Attributes:
        window: how long no progress and no motion must last [s].
        progress: the worst position error must drop by more than this to count as progress [m].
        still: a robot that stays within this distance of where it was counts as still [m].
    """

    window: float = 5.0
    progress: float = 0.005
    still: float = 0.01

    def __post_init__(self) -> None:
        for name in ('window', 'progress', 'still'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be a positive finite number, got {value!r}')


@dataclass(frozen=True)
class LivenessState:
    """Detector state (leading shape ``S``).

    Attributes:
        best_error: the lowest worst-error that counted as progress (S,) [m].
        progress_time: time of the last progress (S,) [s].
        anchor: every robot's position when it last moved more than ``still`` (S, N, 2) [m].
        moved_time: time at which some robot last moved more than ``still`` (S,) [s].
    """

    best_error: FloatArray
    progress_time: FloatArray
    anchor: FloatArray
    moved_time: FloatArray

    def take(self, keep: ArrayLike) -> LivenessState:
        """The state of the rounds ``keep`` (an index into the first axis)."""
        return LivenessState(self.best_error[keep], self.progress_time[keep], self.anchor[keep], self.moved_time[keep])


def start(positions: ArrayLike, errors: ArrayLike, time: float | ArrayLike = 0.0) -> LivenessState:
    """A detector that starts watching at ``time`` [s] (the run's or a goal phase's start).

    Args:
        positions: every robot's position (S, N, 2) [m].
        errors: every robot's distance from its desired position (S, N) [m].
        time: the current time (S,) or scalar [s].
    """
    positions = np.array(positions, dtype=float)
    worst = np.max(np.asarray(errors, dtype=float), axis=-1)
    now = np.broadcast_to(np.asarray(time, dtype=float), worst.shape).copy()
    return LivenessState(best_error=worst, progress_time=now, anchor=positions, moved_time=now.copy())


def update(params: LivenessParams, state: LivenessState, positions: ArrayLike, errors: ArrayLike,
           time: float | ArrayLike) -> tuple[LivenessState, BoolArray]:
    """Feed one tick; returns the new state and whether the run is stalled now (S,).

    Args:
        params: thresholds.
        state: from :func:`start` or the last ``update``.
        positions: every robot's position (S, N, 2) [m].
        errors: every robot's distance from its desired position (S, N) [m].
        time: the current time (S,) or scalar [s].
    """
    positions = np.asarray(positions, dtype=float)
    worst = np.max(np.asarray(errors, dtype=float), axis=-1)
    now = np.broadcast_to(np.asarray(time, dtype=float), worst.shape)
    improved = worst < state.best_error - params.progress
    best = np.where(improved, worst, state.best_error)
    progress_time = np.where(improved, now, state.progress_time)
    offset = positions - state.anchor
    moved = np.any(np.hypot(offset[..., 0], offset[..., 1]) > params.still, axis=-1)
    anchor = np.where(moved[..., None, None], positions, state.anchor)
    moved_time = np.where(moved, now, state.moved_time)
    # A small tolerance so that a window of k ticks of dt is reached at the k-th tick despite rounding.
    horizon = params.window - 1e-9
    stalled = (now - progress_time >= horizon) & (now - moved_time >= horizon)
    return LivenessState(best, progress_time, anchor, moved_time), stalled
