"""Figures and the animation of a recorded run (like the paper's Figs 13-19), with matplotlib."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from iocs_bringup.analysis import Analysis


def _plt() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def figures(a: Analysis, out: Path) -> list[str]:
    """Write the PNGs of one run into ``out``; returns their names."""
    plt = _plt()
    run = a.run
    t = np.arange(run.num_ticks) * run.dt
    n = run.num_agents
    colours = [f'C{i}' for i in range(n)]
    names = []

    fig, ax = plt.subplots(figsize=(7, 6))
    for i in range(n):
        ax.plot(run.poses[:, i, 0], run.poses[:, i, 1], color=colours[i], lw=1.3, label=f'agent {i}')
        ax.plot(a.intermediate_world[:, i, 0], a.intermediate_world[:, i, 1], color=colours[i], lw=0.8, ls='--')
        first = np.flatnonzero(np.isfinite(run.poses[:, i, 0]))
        if len(first):
            ax.plot(*run.poses[first[0], i, :2], 'o', color=colours[i])
            ax.plot(*run.poses[first[-1], i, :2], 's', color=colours[i])
    for k, phase in enumerate(run.formation.phases):
        ax.plot(phase.desired[:, 0], phase.desired[:, 1], 'kx' if k == len(run.formation.phases) - 1 else 'k+',
                ms=10, mew=2)
    if run.scenario:
        arena = run.scenario.arena
        ax.add_patch(plt.Rectangle((0, 0), arena.width, arena.height, fill=False, ls=':', color='0.5'))
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title('Trajectories (solid) and intermediate points (dashed); o start, s end, x desired')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'trajectories.png', dpi=110)
    plt.close(fig)
    names.append('trajectories.png')

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for i in range(n):
        axes[0].plot(t, a.position_error[:, i], color=colours[i], label=f'agent {i}')
        axes[1].plot(t, a.heading_error[:, i], color=colours[i])
    axes[0].axhline(a.summary['convergence_box_m'], color='0.3', ls='--', lw=0.8)
    axes[0].set_yscale('log')
    axes[0].set_ylabel('position error [m]')
    axes[1].set_ylabel('heading - desired [rad]')
    axes[1].set_xlabel('time [s]')
    if a.summary['converged']:
        for ax in axes:
            ax.axvline((a.summary['converged_tick'] + run.formation.phases[-1].start_tick) * run.dt, color='k', ls=':')
    axes[0].legend(fontsize=8)
    axes[0].set_title('Errors over time (dotted: convergence; dashed: the box)')
    fig.tight_layout()
    fig.savefig(out / 'errors.png', dpi=110)
    plt.close(fig)
    names.append('errors.png')

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i in range(n):
        axes[0].plot(t, run.poses[:, i, 2], color=colours[i], label=f'agent {i} body')
        axes[0].plot(t, a.intermediate_heading[:, i], color=colours[i], ls='--')
        axes[1].plot(t, run.psi[:, i], color=colours[i])
        axes[2].plot(t, run.commands[:, i, 1], color=colours[i], lw=0.8)
    axes[0].set_ylabel('heading [rad]')
    axes[0].set_title('Body (solid) and intermediate (dashed) headings, psi, angular velocity')
    axes[1].set_ylabel('psi [rad]')
    axes[2].set_ylabel('omega [rad/s]')
    axes[2].set_xlabel('time [s]')
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / 'orientations.png', dpi=110)
    plt.close(fig)
    names.append('orientations.png')
    return names


def animation(a: Analysis, path: Path, frames: int = 120, fps: int = 15) -> Path:
    """A GIF of the formation: robots with headings, intermediate points, graph edges, goals."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    run = a.run
    n = run.num_agents
    valid = np.flatnonzero(np.all(np.isfinite(run.poses[..., 0]), axis=1))
    if not len(valid):
        raise ValueError('no tick with every pose: nothing to animate')
    picks = valid[np.linspace(0, len(valid) - 1, min(frames, len(valid))).astype(int)]
    xy = run.poses[valid, :, :2].reshape(-1, 2)
    lo, hi = np.nanmin(xy, axis=0), np.nanmax(xy, axis=0)
    if run.scenario:
        lo = np.minimum(lo, 0.0)
        hi = np.maximum(hi, [run.scenario.arena.width, run.scenario.arena.height])
    pad = 0.05 * float(np.max(hi - lo))
    size = 0.03 * float(np.max(hi - lo))
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    goals, = ax.plot([], [], 'kx', ms=9, mew=2)
    edges = [ax.plot([], [], color='0.75', lw=0.8, zorder=0)[0] for _ in run.formation.edges]
    trails = [ax.plot([], [], color=f'C{i}', lw=0.8, alpha=0.6)[0] for i in range(n)]
    bodies = [ax.plot([], [], 'o', color=f'C{i}', ms=8)[0] for i in range(n)]
    noses = [ax.plot([], [], '-', color=f'C{i}', lw=2)[0] for i in range(n)]
    virtual = ax.plot([], [], '+', color='k', ms=6)[0]
    title = ax.set_title('')

    def draw(k: int) -> list[Any]:
        p = run.poses[k]
        d = run.formation.desired_at(int(k))
        goals.set_data(d[:, 0], d[:, 1])
        for line, (i, j) in zip(edges, run.formation.edges, strict=True):
            line.set_data([p[i, 0], p[j, 0]], [p[i, 1], p[j, 1]])
        for i in range(n):
            trails[i].set_data(run.poses[:k + 1, i, 0], run.poses[:k + 1, i, 1])
            bodies[i].set_data([p[i, 0]], [p[i, 1]])
            noses[i].set_data([p[i, 0], p[i, 0] + size * np.cos(p[i, 2])], [p[i, 1], p[i, 1] + size * np.sin(p[i, 2])])
        virtual.set_data(a.intermediate_world[k, :, 0], a.intermediate_world[k, :, 1])
        title.set_text(f'tick {k}  t = {k * run.dt:.2f} s')
        return [goals, *edges, *trails, *bodies, *noses, virtual, title]

    anim = FuncAnimation(fig, draw, frames=picks, blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path
