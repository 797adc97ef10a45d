"""Summaries of samples: one definition for the whole project (pure numpy, no ROS).

:func:`summary` is what every table of errors, latencies or turning efforts reports: the number of
finite values and their median, 90th, 95th and 99th percentiles and maximum, always under the keys
of :data:`SUMMARY_KEYS` (NaN with ``n = 0`` when there is no finite value). Non-finite values (a
run that diverged to inf or overflowed to NaN) are left out and show only in ``n``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from numpy.typing import ArrayLike

#: Percentiles reported by :func:`summary`, besides the median and the maximum.
SUMMARY_PERCENTILES = (90, 95, 99)
#: The keys of every :func:`summary`, in order.
SUMMARY_KEYS = ('median', *(f'p{q}' for q in SUMMARY_PERCENTILES), 'max', 'n')


def summary(values: ArrayLike) -> dict[str, float]:
    """Median, percentiles (``p90``, ``p95``, ``p99``), maximum and count ``n`` of the finite values.

    Any shape is flattened. Values keep their unit (name the unit in the key that holds the summary,
    e.g. ``position_error_px``).
    """
    finite = np.asarray(values, dtype=float).ravel()
    finite = finite[np.isfinite(finite)]
    if not len(finite):
        return {**{key: math.nan for key in SUMMARY_KEYS[:-1]}, 'n': 0}
    out = {'median': float(np.median(finite))}
    out.update({f'p{q}': float(np.percentile(finite, q)) for q in SUMMARY_PERCENTILES})
    out.update({'max': float(np.max(finite)), 'n': int(len(finite))})
    return out


def median_iqr(values: ArrayLike) -> tuple[float | None, tuple[float, float] | None]:
    """Median and interquartile range ``(q1, q3)`` of the finite values; ``(None, None)`` if none."""
    finite = np.asarray(values, dtype=float).ravel()
    finite = finite[np.isfinite(finite)]
    if not len(finite):
        return None, None
    return float(np.median(finite)), (float(np.percentile(finite, 25)), float(np.percentile(finite, 75)))


def column_quantiles(values: ArrayLike) -> dict[str, list[float]]:
    """Per column of a (rows, columns) array, ignoring NaN: ``median``, ``q1`` and ``q3`` (lists).

    A column without any finite value gives NaN.
    """
    table = np.asarray(values, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)  # all-NaN columns: NaN is the answer
        return {'median': np.nanmedian(table, axis=0).tolist(),
                'q1': np.nanpercentile(table, 25, axis=0).tolist(),
                'q3': np.nanpercentile(table, 75, axis=0).tolist()}


def rank_correlation(x: ArrayLike, y: ArrayLike) -> float:
    """Spearman rank correlation of two equally long sequences, in [-1, 1]; NaN for fewer than two values.

    Equal values are ranked in their order of appearance (no averaging of tied ranks), so ties in
    ``y`` count as increasing: read a correlation of short sequences with ties with that in mind.
    """
    rx = np.argsort(np.argsort(np.asarray(x, dtype=float)))
    ry = np.argsort(np.argsort(np.asarray(y, dtype=float)))
    if len(rx) != len(ry):
        raise ValueError(f'sequences of different lengths: {len(rx)} and {len(ry)}')
    if np.std(rx) == 0 or np.std(ry) == 0:
        return math.nan
    return float(np.corrcoef(rx, ry)[0, 1])
