"""One summary of samples for the whole project: keys, values worked out by hand, what is left out."""

import math

import numpy as np
import pytest

from iocs_sim.statistics import SUMMARY_KEYS, column_quantiles, median_iqr, rank_correlation, summary


def test_summary_of_one_to_ten_by_hand():
    s = summary(np.arange(1.0, 11.0))
    assert tuple(s) == SUMMARY_KEYS == ('median', 'p90', 'p95', 'p99', 'max', 'n')
    # Linear interpolation between order statistics: p90 of 1..10 lies at rank 8.1 (0-based) -> 9.1.
    assert s == {'median': 5.5, 'p90': pytest.approx(9.1), 'p95': pytest.approx(9.55), 'p99': pytest.approx(9.91),
                 'max': 10.0, 'n': 10}


def test_summary_leaves_out_non_finite_values_and_flattens():
    s = summary([[1.0, np.inf], [np.nan, 3.0], [2.0, -np.inf]])
    assert s['n'] == 3 and s['median'] == 2.0 and s['max'] == 3.0


def test_summary_of_nothing_finite_has_every_key():
    for empty in ([], [np.nan, np.inf]):
        s = summary(empty)
        assert tuple(s) == SUMMARY_KEYS and s['n'] == 0
        assert all(math.isnan(s[k]) for k in SUMMARY_KEYS[:-1])


def test_median_iqr():
    assert median_iqr([4.0, 1.0, 3.0, 2.0, 5.0]) == (3.0, (2.0, 4.0))
    assert median_iqr([np.nan]) == (None, None)


def test_column_quantiles_ignore_nan_and_give_nan_for_empty_columns():
    table = np.array([[1.0, np.nan, 5.0], [2.0, np.nan, np.nan], [3.0, np.nan, 7.0]])
    q = column_quantiles(table)
    assert q['median'][0] == 2.0 and q['q1'][0] == 1.5 and q['q3'][0] == 2.5
    assert math.isnan(q['median'][1]) and math.isnan(q['q3'][1])
    assert q['median'][2] == 6.0


def test_rank_correlation():
    x = [0.25, 0.5, 1.0, 2.0]
    assert rank_correlation(x, [1.0, 2.0, 3.0, 10.0]) == pytest.approx(1.0)
    assert rank_correlation(x, [9.0, 2.0, 1.0, 0.5]) == pytest.approx(-1.0)
    assert rank_correlation(x, [1.0, 3.0, 2.0, 4.0]) == pytest.approx(0.8)
    assert math.isnan(rank_correlation([1.0], [2.0]))
    with pytest.raises(ValueError, match='different lengths'):
        rank_correlation(x, [1.0, 2.0])
