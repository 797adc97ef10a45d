"""The reproduction report's figures, drawn only from the results passed in (nothing is simulated here).

Lengths are drawn in pixels of the paper's camera plane, converted with the scenario's metres per
pixel; the arena (the camera's field), the convergence box, dt and the switch tick come from the
scenarios the experiments ran. The example trajectories are the rounds the experiments recorded
(:attr:`iocs_sim.experiments.ExperimentResult.examples`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from iocs_agent.scenario import Scenario
from iocs_agent.units import m_to_px
from iocs_sim.experiments import CHECK_TICK, Example, Reproduction
from iocs_sim.plotting import pyplot, save_figure

#: How much floor around the field the trajectory plots show [px] (the faithful eq. 21 loops far out).
VIEW_MARGIN_PX = 200.0
#: Order of the example trajectories of scenario A, by variant name (others follow in their order).
EXAMPLE_ORDER = ('iocs', 'iocs_clipped', 'no_iocs')
#: The scenario-A variants compared with the near-identity baseline (the NID rows are added).
NID_COMPARED = ('iocs', 'iocs_clipped')
BOX_NOTE = 'box: quartiles; line: median; whiskers: 1.5 IQR; red dots: rounds beyond them'


@dataclass(frozen=True)
class Figure:
    """A written figure: its file in the report directory, the report section (A, B or C), alt text."""

    file: str
    section: str
    alt: str


def _field_px(sc: Scenario) -> tuple[float, float]:
    return float(m_to_px(sc.arena.width, sc.metres_per_pixel)), float(m_to_px(sc.arena.height, sc.metres_per_pixel))


def _marker_legend(plt: Any, desired_labels: list[tuple[str, str]]) -> list[Any]:
    """Legend entries for the markers of a trajectory plot (the agents' colours are listed separately)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    handles = [Line2D([], [], marker='o', ls='', color='0.3', ms=5, label='start'),
               Line2D([], [], marker='s', ls='', color='0.3', ms=5, label='end')]
    handles += [Line2D([], [], marker=m, ls='', color='k', ms=9, mew=2, label=label) for m, label in desired_labels]
    handles.append(Rectangle((0, 0), 1, 1, fill=False, ls='--', ec='0.5', label='field of the camera'))
    return handles


def _trajectory_axes(plt: Any, ax: Any, example: Example, title: str, desired_markers: list[str]) -> list[Any]:
    """Draw one example's trajectories in px; returns the agents' line handles."""
    sc = example.scenario
    mpp = sc.metres_per_pixel
    px = m_to_px(example.poses[:, :, :2], mpp)
    lines = []
    for i in range(px.shape[1]):
        line, = ax.plot(px[:, i, 0], px[:, i, 1], lw=1.2, label=f'agent {i}')
        ax.plot(*px[0, i], 'o', color=line.get_color(), ms=5)
        ax.plot(*px[-1, i], 's', color=line.get_color(), ms=5)
        lines.append(line)
    for marker, phase in zip(desired_markers, sc.formation.phases, strict=True):
        ax.plot(*m_to_px(phase.desired, mpp).T, 'k' + marker, ms=10, mew=2)
    width, height = _field_px(sc)
    ax.add_patch(plt.Rectangle((0, 0), width, height, fill=False, ls='--', color='0.5'))
    ax.set_xlim(-VIEW_MARGIN_PX, width + VIEW_MARGIN_PX)
    ax.set_ylim(-VIEW_MARGIN_PX, height + VIEW_MARGIN_PX)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel('x [px]')
    ax.set_ylabel('y [px]')
    ax.set_aspect('equal')
    return lines


def scenario_a_trajectories(out: Path, rep: Reproduction) -> Figure | None:
    """One recorded start of scenario A per example variant, side by side."""
    examples = rep.a.examples
    names = [k for k in EXAMPLE_ORDER if k in examples] + [k for k in examples if k not in EXAMPLE_ORDER]
    if not names:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 5.4), layout='constrained', squeeze=False)
    lines = []
    for ax, name in zip(axes[0], names, strict=True):
        ex = examples[name]
        lines = _trajectory_axes(plt, ax, ex, f'{ex.description}\n{len(ex.poses) - 1} ticks', ['x'])
    fig.legend(handles=lines + _marker_legend(plt, [('x', 'desired position')]), loc='outside lower center',
               ncol=len(lines) + 4, fontsize=9)
    fig.suptitle(f'Scenario A: trajectories from one random start (seed {rep.config.seed_a}); '
                 'lines leaving the view are cut')
    return Figure(save_figure(fig, out / 'fig_a_trajectories.png'), 'A', 'trajectories')


def scenario_a_success(out: Path, rep: Reproduction) -> Figure:
    """Fraction of scenario-A rounds converged by each tick, per variant."""
    plt = pyplot()
    cfg = rep.config
    fig, ax = plt.subplots(figsize=(7.5, 5.6), layout='constrained')
    grid = np.arange(0, cfg.ticks + 1)
    for result in rep.a.variants.values():
        ticks = np.array(result.converged_tick)
        frac = ((ticks[None] > 0) & (ticks[None] <= grid[:, None])).mean(axis=1)
        ax.plot(grid, frac, label=result.description)
    ax.axvline(CHECK_TICK, color='0.6', ls=':', label=f'tick {CHECK_TICK} (the paper\'s ~300 iterations)')
    ax.set_xscale('symlog', linthresh=100)
    ax.set_xlim(0, cfg.ticks)
    ax.set_xlabel(f'tick (dt = {rep.a.scenario.control.dt:g} s; linear to 100, logarithmic beyond)')
    ax.set_ylabel('fraction of rounds converged')
    ax.set_title(f'Scenario A: convergence over {cfg.rounds_a} random starts')
    fig.legend(fontsize=8, loc='outside lower center', ncol=2)
    return Figure(save_figure(fig, out / 'fig_a_success.png'), 'A', 'success')


def scenario_b_switch(out: Path, rep: Reproduction) -> Figure | None:
    """The recorded round of scenario B: trajectories, and every robot's distance to its goal."""
    if not rep.b.examples:
        return None
    ex = next(iter(rep.b.examples.values()))
    sc = ex.scenario
    mpp = sc.metres_per_pixel
    switch = sc.formation.phases[-1].start_tick
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.4), layout='constrained')
    markers = ['+'] * (len(sc.formation.phases) - 1) + ['x']
    lines = _trajectory_axes(plt, axes[0], ex, f'Scenario B, {ex.description}, {len(ex.poses) - 1} ticks', markers)
    axes[0].legend(handles=lines + _marker_legend(plt, [('+', 'first formation'), ('x', 'second formation')]),
                   fontsize=8, loc='upper center', bbox_to_anchor=(0.5, -0.12), ncol=4)
    desired = np.array([sc.formation.desired_at(k) for k in range(ex.poses.shape[0])])
    err = m_to_px(np.linalg.norm(ex.poses[:, :, :2] - desired, axis=-1), mpp)
    for i in range(err.shape[1]):
        axes[1].plot(err[:, i], label=f'agent {i}')
    axes[1].axvline(switch, color='0.6', ls=':', label=f'goal switch (tick {switch})')
    box_px = float(m_to_px(sc.run.convergence_box, mpp))
    axes[1].axhline(box_px, color='0.3', ls='--', lw=0.8, label=f'{box_px:g} px (convergence: within it on each axis)')
    axes[1].set_yscale('log')
    axes[1].set_xlabel(f'tick (dt = {sc.control.dt:g} s)')
    axes[1].set_ylabel('distance to desired position [px]')
    axes[1].set_title(f'Position error; the goal switches at tick {switch}')
    axes[1].legend(fontsize=8, loc='upper center', bbox_to_anchor=(0.5, -0.12), ncol=3)
    return Figure(save_figure(fig, out / 'fig_b_dynamic.png'), 'B', 'dynamic')


def sweep_boxes(out: Path, rep: Reproduction, key: str, label: str, file: str, alt: str) -> Figure | None:
    """Box plots over rounds of one quantity of the faithful lambda sweep, per lambda, one panel per N."""
    faithful = {item['n']: item for item in rep.c if item['reference'] == 'faithful'}
    if not faithful:
        return None
    plt = pyplot()
    cfg = rep.config
    fig, axes = plt.subplots(1, len(faithful), figsize=(4 * len(faithful), 4.4), sharey=(key == 'steps'),
                             layout='constrained', squeeze=False)
    for ax, n in zip(axes[0], sorted(faithful), strict=True):
        data = np.array(faithful[n][key], dtype=float)
        if key == 'steps':
            data[data < 0] = np.nan  # rounds that never converged
        cols = [col[np.isfinite(col)] for col in data.T]
        ax.boxplot(cols, tick_labels=[f'{x:g}' for x in cfg.lambdas_px],
                   flierprops={'markersize': 2, 'markeredgecolor': 'r'})
        ax.set_title(f'N = {n}')
        ax.set_xlabel('lambda [px]')
    axes[0][0].set_ylabel(label)
    fig.suptitle(f'{label} per lambda, faithful eq. 21, {cfg.rounds_c} rounds (the same start for every lambda '
                 f'within a round)\n{BOX_NOTE}', fontsize=10)
    return Figure(save_figure(fig, out / file), 'C', alt)


def nid_comparison(out: Path, rep: Reproduction) -> Figure | None:
    """Scenario A: IOCS against the near-identity baseline, medians with a bar to the 90th percentile."""
    a = rep.a.variants
    nid = [k for k in a if k.startswith('nid')]
    keys = [k for k in NID_COMPARED if k in a] + nid
    if not nid:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4), layout='constrained')
    for ax, (attr, what, unit) in zip(axes, [('heading_error_rad', 'heading error at the end', 'rad'),
                                              ('turning_rad', 'turning effort per agent', 'rad'),
                                              ('centre_error_px', 'robot centre to desired position', 'px')],
                                      strict=True):
        medians = [getattr(a[k], attr)['median'] for k in keys]
        p90 = [getattr(a[k], attr)['p90'] for k in keys]
        ax.bar(range(len(keys)), medians, yerr=[[0] * len(keys), [p - m for p, m in zip(p90, medians, strict=True)]],
               color=[f'C{k}' for k in range(len(keys) - len(nid))] + ['C2'] * len(nid), capsize=3)
        ax.set_xticks(range(len(keys)), keys, rotation=30, fontsize=8)
        if attr != 'heading_error_rad':
            ax.set_yscale('log')
        ax.set_title(what, fontsize=10)
        ax.set_ylabel(f'median, bar to p90 [{unit}]')
    fig.suptitle(f'Scenario A: IOCS against the near-identity diffeomorphism baseline ({rep.config.rounds_a} starts)')
    return Figure(save_figure(fig, out / 'fig_nid.png'), 'A', 'nid')


def draw_figures(out: Path, rep: Reproduction) -> list[Figure]:
    """Write every figure of the report into ``out``; returns those written, in report order per section."""
    figures = [scenario_a_trajectories(out, rep), scenario_a_success(out, rep), nid_comparison(out, rep),
               scenario_b_switch(out, rep),
               sweep_boxes(out, rep, 'cmae', 'CMAE (primary) [rad/s]', 'fig_c_cmae.png', 'cmae'),
               sweep_boxes(out, rep, 'cmae_aligned', 'CMAE, time-aligned [rad/s]', 'fig_c_cmae_aligned.png',
                           'cmae aligned'),
               sweep_boxes(out, rep, 'steps', 'convergence steps [ticks]', 'fig_c_steps.png', 'steps')]
    return [f for f in figures if f is not None]
