"""The paper's claims next to our numbers, each with a verdict computed from our numbers.

Every claim is one function of the results it is about; its thresholds are named below, so a
verdict can be traced to a number and a threshold (and a test can move the number across it).
Steps are ticks (dt = 0.02 s), lambdas are in pixels of the paper's camera plane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from iocs_sim.experiments import CHECK_TICK, Reproduction, VariantResult, sweep_table
from iocs_sim.formatting import interquartile, number, percent
from iocs_sim.statistics import rank_correlation

#: A fraction of rounds that counts as "the agents converge".
CONVERGE_FRACTION = 0.9
#: A median below this many ticks is noted as faster than the paper's ~300.
FASTER_THAN_PAPER_STEPS = 250
#: "CMAE grows with lambda": rank correlation of the medians with lambda above this, for every N.
GROWS_CORRELATION = 0.8
#: "convergence time gets smaller": rank correlation below this, for every N.
SHRINKS_CORRELATION = -0.5
#: The paper's CMAE range [rad/s]; ours agrees if its range of medians overlaps it.
PAPER_CMAE_RAD_S = (0.3, 0.4)
#: "about 400 steps": agrees if the range of our medians overlaps this range of ticks.
ABOUT_400_STEPS = (300, 500)
#: "not dramatically affected": the largest ratio of median steps across lambda within one N below this.
NOT_DRAMATIC_RATIO = 1.5
#: The lambda [px] at which N = 3 and N = 4 are compared (the scenarios' default).
COMPARISON_LAMBDA_PX = 1.0

SweepTable = dict[int, dict[str, Any]]


@dataclass(frozen=True)
class Claim:
    """One row of the claims table: the paper's words and number, ours, the verdict, a note."""

    claim: str
    paper: str
    ours: str
    verdict: str
    note: str = ''


def verdict(agree: bool | None) -> str:
    """``agrees`` (True), ``disagrees`` (False) or ``partly`` (None: the numbers do not decide)."""
    if agree is None:
        return 'partly'
    return 'agrees' if agree else 'disagrees'


def lambda_index(lambdas_px: Sequence[float], value_px: float) -> int | None:
    """Position of the lambda equal to ``value_px`` (to rounding) in ``lambdas_px``; None if absent."""
    for k, lam in enumerate(lambdas_px):
        if math.isclose(lam, value_px, rel_tol=1e-9, abs_tol=1e-12):
            return k
    return None


def without_iocs(no_iocs: VariantResult) -> Claim:
    """Figs 7-8: without IOCS no formation forms (agrees if no round ever converges)."""
    return Claim(
        'Without IOCS no formation forms (Figs 7-8)', 'no convergence',
        f'{percent(no_iocs.success_300)} by tick {CHECK_TICK}, {percent(no_iocs.success_ever)} ever; worst error '
        f'median {number(no_iocs.error_at_300_px["median"])} px at {CHECK_TICK}, '
        f'{number(no_iocs.error_at_end_px["median"])} px at the end',
        verdict(no_iocs.success_ever == 0.0))


def with_iocs(iocs: VariantResult) -> Claim:
    """Figs 9-10: with IOCS the agents arrive after about 300 iterations."""
    fast = (iocs.steps_median if iocs.steps_median is not None else math.inf) < FASTER_THAN_PAPER_STEPS
    return Claim(
        'With IOCS the agents reach the desired positions after about 300 iterations (Figs 9-10)',
        '~300 iterations',
        f'{percent(iocs.success_300)} by tick {CHECK_TICK}, median {number(iocs.steps_median, 0)} ticks '
        f'(IQR {interquartile(iocs.steps_iqr)})',
        verdict(iocs.success_300 >= CONVERGE_FRACTION), 'faster than the paper\'s ~300' if fast else '')


def formation_switch(iocs: VariantResult, switch_tick: int) -> Claim:
    """Figs 11-12: the second formation, given at ``switch_tick``, is reached too."""
    return Claim(
        'The formation switch at iteration 300 converges too (Figs 11-12)', 'converges',
        f'{percent(iocs.extra["before_switch_by_300"])} reach the first formation by {switch_tick}; '
        f'{percent(iocs.success_ever)} the second, median {number(iocs.steps_median, 0)} ticks after the switch',
        verdict(iocs.success_ever >= CONVERGE_FRACTION))


def cmae_grows(table: SweepTable, lambdas_px: Sequence[float]) -> Claim:
    """Fig 20: CMAE grows with lambda (rank correlation of the medians, per N)."""
    trends = {n: rank_correlation(lambdas_px, table[n]['cmae_median']) for n in sorted(table)}
    decided = all(math.isfinite(t) for t in trends.values())
    return Claim(
        'CMAE grows with lambda (Fig 20)', 'grows',
        'rank correlation of median CMAE with lambda: ' + ', '.join(f'N={n}: {t:+.2f}' for n, t in trends.items()),
        verdict(all(t > GROWS_CORRELATION for t in trends.values()) if decided else None))


def cmae_size(table: SweepTable, lambdas_px: Sequence[float]) -> Claim:
    """Fig 20: CMAE of 0.3-0.4 rad/s, read at the largest lambda (primary and time-aligned readings)."""
    top = lambdas_px.index(max(lambdas_px))
    ns = sorted(table)
    primary = [table[n]['cmae_median'][top] for n in ns]
    aligned = [table[n]['cmae_aligned_median'][top] for n in ns]
    low, high = PAPER_CMAE_RAD_S
    return Claim(
        'CMAE is 0.3-0.4 rad/s (Fig 20)', '0.3-0.4 rad/s',
        f'median at lambda = {lambdas_px[top]} px: {min(primary):.3f}-{max(primary):.3f} rad/s (primary), '
        f'{min(aligned):.3f}-{max(aligned):.3f} rad/s (time-aligned)',
        verdict(low <= max(max(primary), max(aligned)) and min(min(primary), min(aligned)) <= high),
        'CMAE (eq. 23) is not fully defined in the paper; four readings are reported (docs/method.md §5)')


def _step_medians(table: SweepTable) -> dict[int, list[float]]:
    return {n: table[n]['steps_median'] for n in sorted(table)}


def steps_about_400(table: SweepTable) -> Claim:
    """Fig 21: convergence takes about 400 steps (range of the medians over N and lambda)."""
    medians = _step_medians(table)
    lo = min(min(v) for v in medians.values())
    hi = max(max(v) for v in medians.values())
    low, high = ABOUT_400_STEPS
    return Claim('Convergence takes ~400 steps (Fig 21)', '~400 steps',
                 f'medians {lo:.0f}-{hi:.0f} steps over N and lambda', verdict(low <= hi and lo <= high))


def steps_shrink_with_lambda(table: SweepTable, lambdas_px: Sequence[float]) -> Claim:
    """Fig 21 caption: as lambda grows the convergence time gets smaller."""
    trends = {n: rank_correlation(lambdas_px, v) for n, v in _step_medians(table).items()}
    return Claim('As lambda grows the convergence time gets smaller (Fig 21 caption)', 'decreases',
                 'rank correlation of median steps with lambda: '
                 + ', '.join(f'N={n}: {t:+.2f}' for n, t in trends.items()),
                 verdict(all(t < SHRINKS_CORRELATION for t in trends.values())))


def steps_not_dramatic(table: SweepTable) -> Claim:
    """Figs 20-21: convergence is not dramatically affected by lambda or N."""
    medians = _step_medians(table)
    ns = sorted(medians)
    spread = max(max(v) / min(v) for v in medians.values())
    first, last = medians[ns[0]], medians[ns[-1]]
    return Claim('Convergence is not dramatically affected by lambda or N (Figs 20-21)', 'not dramatically',
                 f'largest ratio of median steps across lambda within one N: {spread:.2f}; '
                 f'N={ns[0]} {min(first):.0f}-{max(first):.0f}, N={ns[-1]} {min(last):.0f}-{max(last):.0f}',
                 verdict(spread < NOT_DRAMATIC_RATIO))


def three_faster_than_four(table: SweepTable, lambdas_px: Sequence[float]) -> Claim | None:
    """Discussion D: N = 3 converges faster than N = 4, at lambda = COMPARISON_LAMBDA_PX.

    None when the sweep lacks N = 3, N = 4 or that lambda.
    """
    k = lambda_index(lambdas_px, COMPARISON_LAMBDA_PX)
    if k is None or 3 not in table or 4 not in table:
        return None
    three, four = table[3]['steps_median'][k], table[4]['steps_median'][k]
    return Claim('N = 3 converges faster than N = 4 (Discussion D)', 'N=3 faster',
                 f'median steps at lambda = {COMPARISON_LAMBDA_PX:g} px: N=3 {three:.0f}, N=4 {four:.0f}',
                 verdict(three < four))


def paper_claims(rep: Reproduction) -> list[Claim]:
    """Every claim, in the paper's order, from one reproduction (C: the faithful eq. 21 sweep)."""
    a, b = rep.a.variants, rep.b.variants
    lambdas = rep.config.lambdas_px
    rows = [without_iocs(a['no_iocs']), with_iocs(a['iocs']),
            formation_switch(b['iocs'], rep.b.scenario.formation.phases[-1].start_tick)]
    table = sweep_table(rep.c, 'faithful')
    if table:
        rows += [cmae_grows(table, lambdas), cmae_size(table, lambdas), steps_about_400(table),
                 steps_shrink_with_lambda(table, lambdas), steps_not_dramatic(table)]
        three = three_faster_than_four(table, lambdas)
        if three is not None:
            rows.append(three)
    return rows
