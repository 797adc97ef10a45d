"""Each claim's verdict follows from our number and its named threshold; lambda = 1 px is found by value."""

import dataclasses

import pytest

from iocs_sim import claims
from iocs_sim.experiments import VariantResult
from iocs_sim.statistics import summary

LAMBDAS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)


def variant(success_300=1.0, success_ever=1.0, steps_median=192.0, **extra):
    stats = summary([1.0, 2.0])
    return VariantResult(
        name='v', description='v', converged_tick=[], success_300=success_300, success_ever=success_ever,
        steps_median=steps_median, steps_iqr=(176.0, 224.0), position_error_px=stats, heading_error_rad=stats,
        error_at_300_px=stats, error_at_end_px=stats, turning_rad=stats, centre_error_px=stats, left_field=0.0,
        excursion_px=stats, extra=extra)


def sweep(steps=None, cmae=None, aligned=None, ns=(3, 4, 5, 6), lambdas=LAMBDAS):
    """A sweep table: per N the given per-lambda medians (defaults: growing CMAE, steps ~200 + N)."""
    m = len(lambdas)
    return {n: {'steps_median': list(steps[n] if steps else [200.0 + 10 * n + k for k in range(m)]),
                'cmae_median': list(cmae[n] if cmae else [0.02 * k for k in range(m)]),
                'cmae_aligned_median': list(aligned[n] if aligned else [0.01 * k for k in range(m)])}
            for n in ns}


def test_verdict_words():
    assert (claims.verdict(True), claims.verdict(False), claims.verdict(None)) == ('agrees', 'disagrees', 'partly')


def test_without_iocs_flips_when_one_round_converges():
    assert claims.without_iocs(variant(success_300=0.0, success_ever=0.0)).verdict == 'agrees'
    claim = claims.without_iocs(variant(success_300=0.0, success_ever=0.01))
    assert claim.verdict == 'disagrees' and '1 % ever' in claim.ours


def test_with_iocs_threshold_and_note():
    at = claims.CONVERGE_FRACTION
    assert claims.with_iocs(variant(success_300=at)).verdict == 'agrees'
    assert claims.with_iocs(variant(success_300=at - 0.01)).verdict == 'disagrees'
    assert claims.with_iocs(variant(steps_median=claims.FASTER_THAN_PAPER_STEPS - 1)).note
    assert claims.with_iocs(variant(steps_median=claims.FASTER_THAN_PAPER_STEPS)).note == ''
    assert claims.with_iocs(variant(success_300=0.0, steps_median=None)).ours.startswith('0 % by tick 300, median -')


def test_formation_switch_names_the_switch_tick():
    claim = claims.formation_switch(variant(before_switch_by_300=1.0), switch_tick=450)
    assert 'by 450' in claim.ours and claim.verdict == 'agrees'
    assert claims.formation_switch(variant(success_ever=0.5, before_switch_by_300=1.0), 300).verdict == 'disagrees'


def test_cmae_grows_flips_when_one_n_falls_and_is_partly_without_a_trend():
    table = sweep()
    assert claims.cmae_grows(table, LAMBDAS).verdict == 'agrees'
    table[5]['cmae_median'] = table[5]['cmae_median'][::-1]
    claim = claims.cmae_grows(table, LAMBDAS)
    assert claim.verdict == 'disagrees' and 'N=5: -1.00' in claim.ours
    assert claims.cmae_grows(sweep(ns=(3,), lambdas=(1.0,)), (1.0,)).verdict == 'partly'  # one lambda: no trend


def test_cmae_size_is_read_at_the_largest_lambda():
    low = claims.PAPER_CMAE_RAD_S[0]
    below = {n: [0.0] * 7 + [low - 0.01] for n in (3, 4, 5, 6)}
    assert claims.cmae_size(sweep(cmae=below, aligned=below), LAMBDAS).verdict == 'disagrees'
    reaching = {**below, 6: [0.0] * 7 + [low + 0.01]}
    claim = claims.cmae_size(sweep(cmae=reaching, aligned=below), LAMBDAS)
    assert claim.verdict == 'agrees' and 'lambda = 2.0 px' in claim.ours


def test_steps_about_400_overlap():
    near = {n: [150.0] * 7 + [claims.ABOUT_400_STEPS[0]] for n in (3, 4, 5, 6)}
    assert claims.steps_about_400(sweep(steps=near)).verdict == 'agrees'
    short = {n: [150.0] * 7 + [claims.ABOUT_400_STEPS[0] - 1] for n in (3, 4, 5, 6)}
    claim = claims.steps_about_400(sweep(steps=short))
    assert claim.verdict == 'disagrees' and claim.ours == 'medians 150-299 steps over N and lambda'


def test_steps_shrink_with_lambda():
    assert claims.steps_shrink_with_lambda(sweep(), LAMBDAS).verdict == 'disagrees'  # default: growing
    falling = {n: [300.0 - k for k in range(8)] for n in (3, 4, 5, 6)}
    assert claims.steps_shrink_with_lambda(sweep(steps=falling), LAMBDAS).verdict == 'agrees'


def test_not_dramatic_ratio_threshold():
    ratio = claims.NOT_DRAMATIC_RATIO
    calm = {n: [200.0] * 7 + [200.0 * ratio - 1] for n in (3, 4, 5, 6)}
    wild = {n: [200.0] * 7 + [200.0 * ratio + 1] for n in (3, 4, 5, 6)}
    assert claims.steps_not_dramatic(sweep(steps=calm)).verdict == 'agrees'
    assert claims.steps_not_dramatic(sweep(steps=wild)).verdict == 'disagrees'


def test_lambda_is_found_by_value_not_by_position():
    assert claims.lambda_index(LAMBDAS, 1.0) == 3
    assert claims.lambda_index((0.5, 1.0 + 1e-12, 2.0), 1.0) == 1
    assert claims.lambda_index((0.5, 2.0), 1.0) is None
    lambdas = (0.5, 1.0, 2.0)  # lambda = 1 px at position 1; position 3 does not even exist
    steps = {3: [300.0, 150.0, 300.0], 4: [100.0, 200.0, 100.0]}
    claim = claims.three_faster_than_four(sweep(steps=steps, ns=(3, 4), lambdas=lambdas), lambdas)
    assert claim.verdict == 'agrees' and claim.ours == 'median steps at lambda = 1 px: N=3 150, N=4 200'
    steps = {3: [100.0, 250.0, 100.0], 4: [300.0, 200.0, 300.0]}
    assert claims.three_faster_than_four(sweep(steps=steps, ns=(3, 4), lambdas=lambdas), lambdas).verdict == \
        'disagrees'
    assert claims.three_faster_than_four(sweep(ns=(3, 4), lambdas=(0.5, 2.0)), (0.5, 2.0)) is None


def test_claims_serialise_with_the_report_keys():
    row = dataclasses.asdict(claims.without_iocs(variant(success_ever=0.0)))
    assert list(row) == ['claim', 'paper', 'ours', 'verdict', 'note']


@pytest.mark.parametrize('n_missing', [3, 4])
def test_three_against_four_needs_both(n_missing):
    ns = tuple(n for n in (3, 4, 5, 6) if n != n_missing)
    assert claims.three_faster_than_four(sweep(ns=ns), LAMBDAS) is None
