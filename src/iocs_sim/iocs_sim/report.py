"""``iocs reproduce``: run the paper's experiments and write a report (Markdown + JSON) and figures.

Every number in the report comes from :mod:`iocs_sim.experiments` in the same run; the claims
table compares them with the paper's words and gives a verdict computed from the numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from iocs_agent.units import m_to_px
from iocs_sim.experiments import (
    ReproduceConfig,
    VariantResult,
    example_run,
    experiment_a,
    experiment_b,
    experiment_c,
)


def _fmt(value: float | None, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    if abs(value) >= 1e5:
        return f'{value:.2e}'
    return f'{value:.{digits}f}'


def _pct(value: float) -> str:
    return f'{100 * value:.0f} %'


def _spearman(x: list[float], y: list[float]) -> float:
    """Rank correlation of two short sequences (no ties expected)."""
    rx = np.argsort(np.argsort(x))
    ry = np.argsort(np.argsort(y))
    if np.std(rx) == 0 or np.std(ry) == 0:
        return float('nan')
    return float(np.corrcoef(rx, ry)[0, 1])


def _c_table(c: list[dict[str, Any]], lambdas: tuple[float, ...], reference: str = 'faithful') -> dict[int, Any]:
    """Per N: per lambda medians of steps and the CMAE variants."""
    out = {}
    for item in c:
        if item['reference'] != reference:
            continue
        steps = np.array(item['steps'], dtype=float)
        steps[steps < 0] = np.nan
        row = {'converged': item['converged'], 'left_field': item['left_field'],
               'excursion_p90_px': item['excursion_p90_px']}
        row['steps_median'] = np.nanmedian(steps, axis=0).tolist()
        row['steps_q1'] = np.nanpercentile(steps, 25, axis=0).tolist()
        row['steps_q3'] = np.nanpercentile(steps, 75, axis=0).tolist()
        for key in ('cmae', 'cmae_aligned', 'cmae_literal', 'heading_record'):
            values = np.array(item[key], dtype=float)
            row[f'{key}_median'] = np.nanmedian(values, axis=0).tolist()
            row[f'{key}_q3'] = np.nanpercentile(values, 75, axis=0).tolist()
        out[item['n']] = row
    return out


def claims(a: dict[str, VariantResult], b: dict[str, VariantResult], table: dict[int, Any],
           lambdas: tuple[float, ...]) -> list[dict[str, str]]:
    """Each claim of the paper with its number, ours and a verdict computed from ours."""
    rows = []

    def add(claim: str, paper: str, ours: str, agree: bool | None, note: str = '') -> None:
        verdict = 'agrees' if agree else ('partly' if agree is None else 'disagrees')
        rows.append({'claim': claim, 'paper': paper, 'ours': ours, 'verdict': verdict, 'note': note})

    no = a['no_iocs']
    add('Without IOCS no formation forms (Figs 7-8)', 'no convergence',
        f'{_pct(no.success_300)} by tick 300, {_pct(no.success_ever)} ever; worst error median '
        f'{_fmt(no.error_at_300_px["median"])} px at 300, {_fmt(no.error_at_end_px["median"])} px at the end',
        no.success_ever == 0.0)
    io = a['iocs']
    iqr = f'{_fmt(io.steps_iqr[0], 0)}-{_fmt(io.steps_iqr[1], 0)}' if io.steps_iqr else '-'
    add('With IOCS the agents reach the desired positions after about 300 iterations (Figs 9-10)',
        '~300 iterations', f'{_pct(io.success_300)} by tick 300, median {_fmt(io.steps_median, 0)} ticks '
        f'(IQR {iqr})',
        io.success_300 >= 0.9, 'faster than the paper\'s ~300' if (io.steps_median or 1e9) < 250 else '')
    bi = b['iocs']
    add('The formation switch at iteration 300 converges too (Figs 11-12)', 'converges',
        f'{_pct(bi.extra["before_switch_by_300"])} reach the first formation by 300; '
        f'{_pct(bi.success_ever)} the second, median {_fmt(bi.steps_median, 0)} ticks after the switch',
        bi.success_ever >= 0.9)
    ns = sorted(table)
    if ns:
        trends = {n: _spearman(list(lambdas), table[n]['cmae_median']) for n in ns}
        add('CMAE grows with lambda (Fig 20)', 'grows',
            'rank correlation of median CMAE with lambda: ' + ', '.join(f'N={n}: {trends[n]:+.2f}' for n in ns),
            all(t > 0.8 for t in trends.values()) if all(math.isfinite(t) for t in trends.values()) else None)
        top = [table[n]['cmae_median'][-1] for n in ns]
        aligned = [table[n]['cmae_aligned_median'][-1] for n in ns]
        add('CMAE is 0.3-0.4 rad/s (Fig 20)', '0.3-0.4 rad/s',
            f'median at lambda = {lambdas[-1]} px: {min(top):.3f}-{max(top):.3f} rad/s (primary), '
            f'{min(aligned):.3f}-{max(aligned):.3f} rad/s (time-aligned)',
            0.3 <= max(max(top), max(aligned)) and min(min(top), min(aligned)) <= 0.4,
            'CMAE (eq. 23) is not fully defined in the paper; four readings are reported (method.md 5)')
        medians = {n: table[n]['steps_median'] for n in ns}
        lo = min(min(v) for v in medians.values())
        hi = max(max(v) for v in medians.values())
        add('Convergence takes ~400 steps (Fig 21)', '~400 steps', f'medians {lo:.0f}-{hi:.0f} steps over N and lambda',
            300 <= hi and lo <= 500)
        step_trend = {n: _spearman(list(lambdas), medians[n]) for n in ns}
        add('As lambda grows the convergence time gets smaller (Fig 21 caption)', 'decreases',
            'rank correlation of median steps with lambda: '
            + ', '.join(f'N={n}: {step_trend[n]:+.2f}' for n in ns),
            all(t < -0.5 for t in step_trend.values()))
        spread = max(max(v) / min(v) for v in medians.values())
        add('Convergence is not dramatically affected by lambda or N (Figs 20-21)', 'not dramatically',
            f'largest ratio of median steps across lambda within one N: {spread:.2f}; N=3 {min(medians[ns[0]]):.0f}'
            f'-{max(medians[ns[0]]):.0f}, N={ns[-1]} {min(medians[ns[-1]]):.0f}-{max(medians[ns[-1]]):.0f}',
            spread < 1.5)
        if 3 in medians and 4 in medians:
            add('N = 3 converges faster than N = 4 (Discussion D)', 'N=3 faster',
                f'median steps at lambda = 1 px: N=3 {medians[3][3]:.0f}, N=4 {medians[4][3]:.0f}',
                medians[3][3] < medians[4][3])
    return rows


# -- figures ---------------------------------------------------------------------------------

def _plt() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _trajectory_axes(ax: Any, sc: Any, poses: np.ndarray, desired_phases: list[np.ndarray], title: str) -> None:
    mpp = sc.metres_per_pixel
    px = m_to_px(poses[:, 0, :, :2], mpp)
    for i in range(px.shape[1]):
        line, = ax.plot(px[:, i, 0], px[:, i, 1], lw=1.2, label=f'agent {i}')
        ax.plot(*px[0, i], 'o', color=line.get_color(), ms=5)
        ax.plot(*px[-1, i], 's', color=line.get_color(), ms=5)
    for k, d in enumerate(desired_phases):
        ax.plot(*m_to_px(d, mpp).T, 'kx' if k == len(desired_phases) - 1 else 'k+', ms=10, mew=2)
    ax.add_patch(_plt().Rectangle((0, 0), 640, 480, fill=False, ls='--', color='0.5'))
    ax.set_title(title, fontsize=10)
    ax.set_xlabel('x [px]')
    ax.set_ylabel('y [px]')
    ax.set_aspect('equal')


def figures(out: Path, cfg: ReproduceConfig, a: dict[str, VariantResult], table: dict[int, Any],
            c: list[dict[str, Any]]) -> list[str]:
    """Write the PNG figures; returns their file names."""
    plt = _plt()
    names = []

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    for ax, (title, overrides) in zip(axes, [
        ('with IOCS (faithful eq. 21)', ()), ('with IOCS, clipped eq. 21', ('control.reference=clipped',)),
        ('without IOCS', ('control.iocs=false',))], strict=True):
        sc, res = example_run(cfg, 'paper_static', overrides, 300, cfg.seed_a)
        _trajectory_axes(ax, sc, res.poses, [p.desired for p in sc.formation.phases], f'Scenario A, {title}, 300 ticks')
        ax.set_xlim(-200, 840)
        ax.set_ylim(-200, 680)
    axes[0].legend(fontsize=8, loc='upper right')
    fig.suptitle('Trajectories from one random start (o start, s end, x desired); dashed: the 640x480 field')
    fig.tight_layout()
    fig.savefig(out / 'fig_a_trajectories.png', dpi=110)
    plt.close(fig)
    names.append('fig_a_trajectories.png')

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for result in a.values():
        ticks = np.array(result.converged_tick)
        grid = np.arange(0, cfg.ticks + 1)
        frac = ((ticks[None] > 0) & (ticks[None] <= grid[:, None])).mean(axis=1)
        ax.plot(grid, frac, label=result.description)
    ax.axvline(300, color='0.6', ls=':')
    ax.set_xscale('symlog', linthresh=100)
    ax.set_xlabel('tick (dt = 0.02 s)')
    ax.set_ylabel('fraction of rounds converged')
    ax.set_title(f'Scenario A: convergence over {cfg.rounds_a} random starts')
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / 'fig_a_success.png', dpi=110)
    plt.close(fig)
    names.append('fig_a_success.png')

    sc, res = example_run(cfg, 'paper_dynamic', ('control.reference=clipped',), 300, cfg.seed_b)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    _trajectory_axes(axes[0], sc, res.poses, [p.desired for p in sc.formation.phases],
                     'Scenario B (clipped eq. 21): + first, x second formation')
    desired = np.array([sc.formation.desired_at(k) for k in range(res.poses.shape[0])])
    err = m_to_px(np.linalg.norm(res.poses[:, 0, :, :2] - desired, axis=-1), sc.metres_per_pixel)
    for i in range(err.shape[1]):
        axes[1].plot(err[:, i], label=f'agent {i}')
    axes[1].axvline(300, color='0.6', ls=':')
    axes[1].axhline(6, color='0.3', ls='--', lw=0.8)
    axes[1].set_yscale('log')
    axes[1].set_xlabel('tick')
    axes[1].set_ylabel('distance to desired position [px]')
    axes[1].set_title('Position error; the goal switches at tick 300')
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'fig_b_dynamic.png', dpi=110)
    plt.close(fig)
    names.append('fig_b_dynamic.png')

    faithful = {item['n']: item for item in c if item['reference'] == 'faithful'}
    for key, label, fname in (
        ('cmae', 'CMAE (primary) [rad/s]', 'fig_c_cmae.png'),
        ('steps', 'convergence steps', 'fig_c_steps.png'),
        ('cmae_aligned', 'CMAE, time-aligned [rad/s]', 'fig_c_cmae_aligned.png'),
    ):
        fig, axes = plt.subplots(1, len(faithful), figsize=(4 * len(faithful), 4), sharey=(key == 'steps'))
        axes = np.atleast_1d(axes)
        for ax, n in zip(axes, sorted(faithful), strict=True):
            data = np.array(faithful[n][key], dtype=float)
            if key == 'steps':
                data[data < 0] = np.nan
            cols = [col[np.isfinite(col)] for col in data.T]
            ax.boxplot(cols, tick_labels=[f'{x:g}' for x in cfg.lambdas_px], flierprops={'markersize': 2,
                                                                                   'markeredgecolor': 'r'})
            ax.set_title(f'N = {n}')
            ax.set_xlabel('lambda [px]')
        axes[0].set_ylabel(label)
        fig.suptitle(f'{label} per lambda, {cfg.rounds_c} rounds (same start for every lambda within a round)')
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
        names.append(fname)

    nid = [k for k in a if k.startswith('nid')]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, (attr, label) in zip(axes, [('heading_error_rad', 'heading error at the end [rad]'),
                                        ('turning_rad', 'turning effort per agent [rad]'),
                                        ('centre_error_px', 'robot centre to desired [px]')], strict=True):
        keys = ['iocs', 'iocs_clipped', *nid]
        ax.bar(range(len(keys)), [getattr(a[k], attr)['median'] for k in keys],
               yerr=[[0] * len(keys), [getattr(a[k], attr)['p90'] - getattr(a[k], attr)['median'] for k in keys]],
               color=['C0', 'C1'] + ['C2'] * len(nid), capsize=3)
        ax.set_xticks(range(len(keys)), keys, rotation=30, fontsize=8)
        if attr != 'heading_error_rad':
            ax.set_yscale('log')
        ax.set_title(label + ' (median, bar to p90)', fontsize=9)
    fig.suptitle('Scenario A: IOCS against the near-identity diffeomorphism baseline')
    fig.tight_layout()
    fig.savefig(out / 'fig_nid.png', dpi=110)
    plt.close(fig)
    names.append('fig_nid.png')
    return names


# -- report ----------------------------------------------------------------------------------

def _variant_table(results: dict[str, VariantResult], after_switch: bool = False) -> list[str]:
    lines = ['| variant | by 300 | ever | steps median [IQR] | pos. error px (med/p90) | heading rad (med/p90) | '
             'turning rad (med) | left field | excursion px (p50/p90) |', '|' + '---|' * 9]
    for r in results.values():
        iqr = f'[{_fmt(r.steps_iqr[0], 0)}-{_fmt(r.steps_iqr[1], 0)}]' if r.steps_iqr else ''
        lines.append(
            f'| {r.description} | {_pct(r.success_300) if not after_switch else "-"} | {_pct(r.success_ever)} | '
            f'{_fmt(r.steps_median, 0)} {iqr} | {_fmt(r.position_error_px["median"], 2)} / '
            f'{_fmt(r.position_error_px["p90"], 2)} | {_fmt(r.heading_error_rad["median"], 3)} / '
            f'{_fmt(r.heading_error_rad["p90"], 3)} | {_fmt(r.turning_rad["median"], 1)} | {_pct(r.left_field)} | '
            f'{_fmt(r.excursion_px["median"], 0)} / {_fmt(r.excursion_px["p90"], 0)} |')
    return lines


def write_report(out: Path, cfg: ReproduceConfig, a: dict[str, VariantResult], b: dict[str, VariantResult],
                 c: list[dict[str, Any]], figs: list[str], timings: dict[str, float], quick: bool) -> Path:
    table = _c_table(c, cfg.lambdas_px)
    clipped_table = _c_table(c, cfg.lambdas_px, 'clipped')
    rows = claims(a, b, table, cfg.lambdas_px)
    data = {
        'config': {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
        'quick': quick,
        'timings_s': timings,
        'platform': platform.platform(),
        'A': {k: dataclasses.asdict(v) for k, v in a.items()},
        'B': {k: dataclasses.asdict(v) for k, v in b.items()},
        'C': {'per_n': {str(k): v for k, v in table.items()},
              'per_n_clipped': {str(k): v for k, v in clipped_table.items()}, 'raw': c},
        'claims': rows,
    }
    (out / 'report.json').write_text(json.dumps(data, default=float))
    lam = cfg.lambdas_px
    md = [
        '# Reproduction of the IOCS paper' + (' (quick run: small sizes, not the paper\'s)' if quick else ''),
        '',
        f'Generated by `iocs reproduce` in {sum(timings.values()):.0f} s. Seeds: A {cfg.seed_a}, B {cfg.seed_b}, '
        f'C {cfg.seed_c} + N. Rounds: A {cfg.rounds_a}, B {cfg.rounds_b}, C {cfg.rounds_c} per N and lambda. '
        f'Up to {cfg.ticks} ticks after the last goal switch; convergence = every robot within 6 px of its '
        'desired position on both axes (the controlled point for NID). The paper\'s simulations have no wheel '
        'limits; rows with "saturation" use the e-puck\'s (0.1288 m/s per wheel, 0.0025 m/px). '
        'Reading of the equations: ../shared/design/method.md. All numbers are in report.json.',
        '',
        '## Claims',
        '',
        '| claim | paper | ours | verdict | note |',
        '|---|---|---|---|---|',
        *[f'| {r["claim"]} | {r["paper"]} | {r["ours"]} | **{r["verdict"]}** | {r["note"]} |' for r in rows],
        '',
        '## A: scenario A, with and without IOCS (Figs 7-10)',
        '',
        *_variant_table(a),
        '',
        '"pos. error" and "heading" are at the convergence tick (at the last tick for rounds that never converge); '
        'heading error is against the common frame (0 rad). "left field": a robot left the 640x480 px field.',
        '',
        '![trajectories](fig_a_trajectories.png)',
        '',
        '![success](fig_a_success.png)',
        '',
        '![nid](fig_nid.png)',
        '',
        '## B: formation switch at tick 300 (Figs 11-12)',
        '',
        *_variant_table(b, after_switch=True),
        '',
        *[f'- {r.description}: {_pct(r.extra["before_switch_by_300"])} reach the first formation before the switch '
          f'(median {_fmt(r.extra["before_switch_steps_median"], 0)} ticks); steps are counted from the switch.'
          for r in b.values()],
        '',
        '![dynamic](fig_b_dynamic.png)',
        '',
        '## C: the lambda sweep (Figs 20-21)',
        '',
        'Median over rounds per lambda [px]. CMAE (primary) = mean over agents of |mean |omega| until convergence at '
        'lambda = 0.25 minus the same at lambda| [rad/s]; time-aligned = tick-by-tick |omega(0.25) - omega(lambda)| '
        'accumulated until convergence / T; literal = |theta(T, 0.25) - theta(T, lambda)| / T; heading record = '
        'tick-by-tick |wrap(theta(0.25) - theta(lambda))| until convergence / T (method.md 5).',
        '',
    ]
    for title, tab in (('faithful eq. 21', table), ('clipped eq. 21', clipped_table)):
        if not tab:
            continue
        md += [f'### {title}', '', '| N | quantity | ' + ' | '.join(f'{x:g}' for x in lam) + ' |',
               '|---|---|' + '---|' * len(lam)]
        for n, row in sorted(tab.items()):
            md.append(f'| {n} | converged | ' + ' | '.join(_pct(v) for v in row['converged']) + ' |')
            md.append(f'| {n} | steps | ' + ' | '.join(f'{v:.0f}' for v in row['steps_median']) + ' |')
            for key in ('cmae', 'cmae_aligned', 'cmae_literal', 'heading_record'):
                md.append(f'| {n} | {key} | ' + ' | '.join(_fmt(v, 3) for v in row[f'{key}_median']) + ' |')
            md.append(f'| {n} | left field | ' + ' | '.join(_pct(v) for v in row['left_field']) + ' |')
        md.append('')
    md += ['![cmae](fig_c_cmae.png)', '', '![cmae aligned](fig_c_cmae_aligned.png)', '', '![steps](fig_c_steps.png)',
           '', '## Timings', '', *[f'- {k}: {v:.1f} s' for k, v in timings.items()], '']
    path = out / 'report.md'
    path.write_text('\n'.join(md))
    return path


def reproduce(output: str | Path, config_dir: str | Path, quick: bool = False, workers: int = 2,
              rounds_c: int | None = None, show: Callable[[str], None] | None = None) -> Path:
    """Run experiments A, B, C, write report.md, report.json and the figures into ``output``."""
    from tqdm import tqdm

    cfg = ReproduceConfig(Path(config_dir), workers=workers)
    if quick:
        cfg = cfg.quick()
    if rounds_c is not None:
        cfg = dataclasses.replace(cfg, rounds_c=rounds_c)
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    n_a = 5 + len(cfg.nid_offsets_px)
    with tqdm(total=n_a + 2 + len(cfg.ns_c) * len(cfg.c_references) + 1, desc='reproduce', unit='step') as bar:
        def tick(label: str) -> Callable[[int], None]:
            last = [0]

            def advance(k: int) -> None:
                bar.set_postfix_str(label)
                bar.update(k - last[0])
                last[0] = k
            return advance
        t = time.monotonic()
        a = experiment_a(cfg, tick('A'))
        timings['A'] = time.monotonic() - t
        t = time.monotonic()
        b = experiment_b(cfg, tick('B'))
        timings['B'] = time.monotonic() - t
        t = time.monotonic()
        c = experiment_c(cfg, tick('C'))
        timings['C'] = time.monotonic() - t
        t = time.monotonic()
        figs = figures(out, cfg, a, _c_table(c, cfg.lambdas_px), c)
        bar.update(1)
        timings['figures'] = time.monotonic() - t
    path = write_report(out, cfg, a, b, c, figs, timings, quick)
    if show:
        show(f'wrote {path}, report.json and {len(figs)} figures')
    return path
