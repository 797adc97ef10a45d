"""Figures and the animation of a recorded run (like the paper's Figs 13-19), with matplotlib.

Runs through the rendered camera carry the simulator's true poses: there the paths (and the
animation's robots) are the true ones, and the poses the vision node measured, with their gaps, are
drawn as a second layer of dots. Every heading is drawn wrapped to [-pi, pi), like psi, and broken
where it wraps. Lines go through the ticks that have a value and bridge those without one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from iocs_agent.geometry import wrap_angle
from iocs_bringup.analysis import Analysis
from iocs_sim.plotting import pyplot

FloatArray = NDArray[np.float64]
DPI = 120


def paths_of(a: Analysis) -> tuple[FloatArray, str]:
    """The poses (T, N, 3) to draw as the robots' paths and what they are: the simulator's true
    poses when the bag has them, else the recorded poses."""
    run = a.run
    if run.truth is not None:
        return run.truth, 'true path (simulator)'
    return run.poses, 'path (recorded poses)'


def wrapped_for_plot(angle: FloatArray) -> FloatArray:
    """Angles (T, ...) [rad] wrapped to [-pi, pi), with NaN inserted where consecutive values jump by
    more than pi, so that a wrap is not drawn as a line across the axes."""
    wrapped = wrap_angle(angle)
    out = wrapped.copy()
    jump = np.abs(np.diff(wrapped, axis=0)) > np.pi
    out[1:][jump] = np.nan
    return out


def _angle_axis(ax: Any) -> None:
    ax.set_ylim(-np.pi - 0.2, np.pi + 0.2)
    ax.set_yticks([-np.pi, -np.pi / 2, 0, np.pi / 2, np.pi], ['-π', '-π/2', '0', 'π/2', 'π'])


def _finite(xy: FloatArray) -> FloatArray:
    """The rows (T, 2) with both values: a line through them bridges the ticks without a value (a
    robot's path is continuous; the dots of the measured poses show where values are)."""
    return xy[np.isfinite(xy).all(axis=1)]


def _series(ax: Any, t: FloatArray, y: FloatArray, wrapped: bool = False, **style: Any) -> Any:
    """A line through the samples that have a value (bridging ticks without one), angles wrapped."""
    ok = np.isfinite(y)
    return ax.plot(t[ok], wrapped_for_plot(y[ok]) if wrapped else y[ok], **style)[0]


def _title(a: Analysis, what: str) -> str:
    s = a.summary
    return f'{what}: {s["scenario"] or "run"} ({s["agents"]} agents, {s["mode"]})'


def _events(ax: Any, a: Analysis, label: bool) -> list[Any]:
    """Vertical lines at each formation switch and at convergence; returns the legend handles."""
    run = a.run
    handles = []
    for phase in run.formation.phases[1:]:
        h = ax.axvline(phase.start_tick * run.dt, color='0.45', ls='-.', lw=1.0,
                       label=f'formation switch (tick {phase.start_tick})' if label else None)
        handles.append(h)
    tick = a.summary['converged_tick_of_run']
    if tick is not None:
        source = ' of the vision poses' if run.truth is not None else ''
        h = ax.axvline(tick * run.dt, color='k', ls=':', lw=1.2,
                       label=f'convergence{source} (tick {tick})' if label else None)
        handles.append(h)
    return handles


def _agent_handles(plt: Any, n: int) -> list[Any]:
    from matplotlib.lines import Line2D
    return [Line2D([], [], color=f'C{i}', lw=2, label=f'agent {i}') for i in range(n)]


def _arena(plt: Any, ax: Any, a: Analysis) -> Any | None:
    if a.run.scenario is None:
        return None
    arena = a.run.scenario.arena
    return ax.add_patch(plt.Rectangle((0, 0), arena.width, arena.height, fill=False, ls=':', lw=1.0, color='0.4',
                                      label='arena'))


def trajectories_figure(a: Analysis) -> Any:
    """Paths, intermediate points, start and end, desired positions of every phase, the arena."""
    from matplotlib.lines import Line2D

    plt = pyplot()
    run = a.run
    n = run.num_agents
    paths, path_label = paths_of(a)
    fig, ax = plt.subplots(figsize=(8.5, 5.6), layout='constrained')
    for i in range(n):
        c = f'C{i}'
        ax.plot(*_finite(paths[:, i, :2]).T, color=c, lw=1.4)
        if run.truth is not None:
            ax.plot(run.poses[:, i, 0], run.poses[:, i, 1], '.', color=c, ms=1.5, alpha=0.6)
        ax.plot(*_finite(a.intermediate_world[:, i]).T, color=c, lw=0.7, ls='--', alpha=0.8)
        seen = np.flatnonzero(np.isfinite(paths[:, i, 0]))
        if len(seen):
            ax.plot(*paths[seen[0], i, :2], 'o', color=c, ms=6)
            ax.plot(*paths[seen[-1], i, :2], 's', color=c, ms=6, mec='k', mew=0.6)
    phases = run.formation.phases
    for k, phase in enumerate(phases):
        final = k == len(phases) - 1
        ax.plot(phase.desired[:, 0], phase.desired[:, 1], 'kx' if final else 'k+', ms=10, mew=2)
    arena = _arena(plt, ax, a)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(_title(a, 'Trajectories'))
    k = 'k'
    styles = [Line2D([], [], color=k, lw=1.4, label=path_label)]
    if run.truth is not None:
        styles.append(Line2D([], [], color=k, ls='', marker='.', ms=4, label='vision poses (gaps: not seen)'))
    styles += [Line2D([], [], color=k, lw=0.7, ls='--', label='intermediate point'),
               Line2D([], [], color=k, ls='', marker='o', label='start'),
               Line2D([], [], color=k, ls='', marker='s', label='end (last tick recorded)'),
               Line2D([], [], color=k, ls='', marker='x', ms=8, mew=2,
                      label='desired' + (' (last phase)' if len(phases) > 1 else ''))]
    if len(phases) > 1:
        styles.append(Line2D([], [], color=k, ls='', marker='+', ms=9, mew=2, label='desired (earlier phases)'))
    if arena is not None:
        styles.append(arena)
    fig.legend(handles=_agent_handles(plt, n) + styles, loc='outside right upper', fontsize=8, frameon=False)
    return fig


def errors_figure(a: Analysis) -> Any:
    """Position and heading errors over time, with the box, the formation switches and convergence."""
    from matplotlib.lines import Line2D

    plt = pyplot()
    run = a.run
    n = run.num_agents
    t = np.arange(run.num_ticks) * run.dt
    truth = a.true_position_error is not None
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, layout='constrained')
    for i in range(n):
        c = f'C{i}'
        if truth:
            _series(axes[0], t, a.true_position_error[:, i], color=c, lw=1.2)
            axes[0].plot(t, a.position_error[:, i], '.', color=c, ms=1.2, alpha=0.6)
            _series(axes[1], t, a.true_heading_error[:, i], wrapped=True, color=c, lw=1.2)
            axes[1].plot(t, a.heading_error[:, i], '.', color=c, ms=1.2, alpha=0.6)
        else:
            _series(axes[0], t, a.position_error[:, i], color=c, lw=1.2)
            _series(axes[1], t, a.heading_error[:, i], wrapped=True, color=c, lw=1.2)
    box = a.summary['convergence_box_m']
    box_line = axes[0].axhline(box, color='0.3', ls='--', lw=0.8, label=f'convergence box: {box * 1e3:g} mm per axis')
    events = _events(axes[0], a, label=True)
    _events(axes[1], a, label=False)
    axes[0].set_yscale('log')
    _angle_axis(axes[1])
    axes[0].set_ylabel('position error [m]\n(controlled point to desired)')
    axes[1].set_ylabel('heading - desired [rad]\n(wrapped to [-π, π))')
    axes[1].set_xlabel('time [s] (tick × dt)')
    axes[0].set_title(_title(a, 'Errors'))
    styles: list[Any] = []
    if truth:
        styles = [Line2D([], [], color='k', lw=1.2, label='true pose (simulator)'),
                  Line2D([], [], color='k', ls='', marker='.', ms=4, label='vision pose')]
    fig.legend(handles=_agent_handles(plt, n) + styles + [box_line, *events], loc='outside right upper', fontsize=8,
               frameon=False)
    return fig


def orientations_figure(a: Analysis) -> Any:
    """Body and intermediate headings, psi and the commanded angular velocity over time."""
    from matplotlib.lines import Line2D

    plt = pyplot()
    run = a.run
    n = run.num_agents
    t = np.arange(run.num_ticks) * run.dt
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, layout='constrained')
    for i in range(n):
        c = f'C{i}'
        _series(axes[0], t, run.poses[:, i, 2], wrapped=True, color=c, lw=1.2)
        _series(axes[0], t, a.intermediate_heading[:, i], wrapped=True, color=c, lw=0.8, ls='--')
        _series(axes[1], t, run.psi[:, i], wrapped=True, color=c, lw=1.2)
        _series(axes[2], t, run.commands[:, i, 1], color=c, lw=0.8)
    events = _events(axes[0], a, label=True)
    for ax in axes[1:]:
        _events(ax, a, label=False)
    for ax in axes[:2]:
        _angle_axis(ax)
    source = 'vision poses' if run.truth is not None else 'recorded poses'
    axes[0].set_ylabel(f'heading [rad] of the\n{source}, wrapped')
    axes[1].set_ylabel('psi [rad]\n(wrapped)')
    axes[2].set_ylabel('omega [rad/s]\n(commanded)')
    axes[2].set_xlabel('time [s] (tick × dt)')
    axes[0].set_title(_title(a, 'Headings, psi, omega'))
    styles = [Line2D([], [], color='k', lw=1.2, label='body heading θ'),
              Line2D([], [], color='k', lw=0.8, ls='--', label='intermediate heading θ - ψ')]
    fig.legend(handles=_agent_handles(plt, n) + styles + events, loc='outside right upper', fontsize=8, frameon=False)
    return fig


def figures(a: Analysis, out: Path) -> list[str]:
    """Write the PNGs of one run into ``out``; returns their names."""
    plt = pyplot()
    names = []
    for name, make in (('trajectories.png', trajectories_figure), ('errors.png', errors_figure),
                       ('orientations.png', orientations_figure)):
        fig = make(a)
        fig.savefig(out / name, dpi=DPI, bbox_inches='tight', pad_inches=0.1)
        plt.close(fig)
        names.append(name)
    return names


def animation(a: Analysis, path: Path, frames: int = 120, fps: int = 15) -> Path:
    """A GIF of the formation: robots with headings, trails, intermediate points, graph edges, goals,
    the arena; in camera runs the robots are the true poses and the vision poses small rings."""
    from matplotlib.lines import Line2D
    from PIL import Image

    plt = pyplot()
    run = a.run
    n = run.num_agents
    paths, path_label = paths_of(a)
    valid = np.flatnonzero(np.all(np.isfinite(paths[..., 0]), axis=1))
    if not len(valid):
        raise ValueError('no tick with every pose: nothing to animate')
    picks = valid[np.linspace(0, len(valid) - 1, min(frames, len(valid))).astype(int)]
    xy = paths[valid, :, :2].reshape(-1, 2)
    lo, hi = np.nanmin(xy, axis=0), np.nanmax(xy, axis=0)
    if run.scenario:
        lo = np.minimum(lo, 0.0)
        hi = np.maximum(hi, [run.scenario.arena.width, run.scenario.arena.height])
    pad = 0.05 * float(np.max(hi - lo))
    size = 0.03 * float(np.max(hi - lo))
    fig, ax = plt.subplots(figsize=(7, 6.2), layout='constrained')
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    arena = _arena(plt, ax, a)
    goals, = ax.plot([], [], 'kx', ms=9, mew=2)
    edges = [ax.plot([], [], color='0.75', lw=0.8, zorder=0)[0] for _ in run.formation.edges]
    trails = [ax.plot([], [], color=f'C{i}', lw=0.8, alpha=0.6)[0] for i in range(n)]
    bodies = [ax.plot([], [], 'o', color=f'C{i}', ms=8)[0] for i in range(n)]
    noses = [ax.plot([], [], '-', color=f'C{i}', lw=2)[0] for i in range(n)]
    seen = [ax.plot([], [], 'o', mfc='none', mec=f'C{i}', ms=12, mew=0.8)[0] for i in range(n)] \
        if run.truth is not None else []
    virtual = ax.plot([], [], '+', color='k', ms=6)[0]
    title = fig.suptitle(' ', fontsize=10)  # constrained layout makes room for a suptitle, not always for a title
    k = 'k'
    legend = [Line2D([], [], color=k, ls='', marker='o', ms=7, label='robot and heading'),
              Line2D([], [], color=k, lw=0.8, alpha=0.6, label=path_label.replace('path', 'trail'))]
    if seen:
        legend.append(Line2D([], [], color=k, ls='', marker='o', mfc='none', ms=10, mew=0.8,
                             label='vision pose (none: not seen)'))
    legend += [Line2D([], [], color=k, ls='', marker='+', label='intermediate point'),
               Line2D([], [], color=k, ls='', marker='x', ms=8, mew=2, label='desired position'),
               Line2D([], [], color='0.75', lw=0.8, label='graph edge (observer, observed)')]
    if arena is not None:
        legend.append(arena)
    fig.legend(handles=_agent_handles(plt, n) + legend, loc='outside lower center', ncol=3, fontsize=8, frameon=False)
    phases = run.formation.phases

    def draw(tick: int) -> list[Any]:
        p = paths[tick]
        phase = run.formation.phase_at(int(tick))
        d = run.formation.desired_at(int(tick))
        goals.set_data(d[:, 0], d[:, 1])
        for line, (i, j) in zip(edges, run.formation.edges, strict=True):
            line.set_data([p[i, 0], p[j, 0]], [p[i, 1], p[j, 1]])
        for i in range(n):
            trails[i].set_data(*_finite(paths[:tick + 1, i, :2]).T)
            bodies[i].set_data([p[i, 0]], [p[i, 1]])
            noses[i].set_data([p[i, 0], p[i, 0] + size * np.cos(p[i, 2])], [p[i, 1], p[i, 1] + size * np.sin(p[i, 2])])
        for i, ring in enumerate(seen):
            ring.set_data([run.poses[tick, i, 0]], [run.poses[tick, i, 1]])
        virtual.set_data(a.intermediate_world[tick, :, 0], a.intermediate_world[tick, :, 1])
        where = f', phase {phase} (from tick {phases[phase].start_tick})' if len(phases) > 1 else ''
        title.set_text(f'{a.summary["scenario"] or "run"}: tick {tick} of the run, t = {tick * run.dt:.2f} s{where}')
        return [goals, *edges, *trails, *bodies, *noses, *seen, virtual, title]

    moving = draw(picks[-1])  # lay out once, with the last (longest) title, and keep that layout
    fig.canvas.draw()
    fig.set_layout_engine('none')
    # Draw what does not move (axes, ticks, legend, arena) once and only the moving artists per
    # frame: a full redraw per frame, as FuncAnimation saves, costs about ten times as much.
    for artist in moving:
        artist.set_animated(True)
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for tick in picks:
        fig.canvas.restore_region(background)
        for artist in draw(int(tick)):
            fig.draw_artist(artist)
        rgba = np.asarray(fig.canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3].copy()).convert('P', palette=Image.Palette.ADAPTIVE))
    plt.close(fig)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
    return path
