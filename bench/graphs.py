#!/usr/bin/env python3
"""Convergence against N for each graph generator (docs/formations.md), in the batch simulator.

Two settings, both with the agents' own control law (iocs_sim.batch):

- ``px``: the paper's plane (scenario A's gains, clipped eq. 21, lambda = 1 px, 6 px box, no wheel
  limits, point robots), desired positions on a circle of radius 200 px around (320, 240) px, starts
  uniform in [20, 620] x [20, 460] px (issue 14's setting).
- ``epuck``: a generated scenario (iocs_agent.generate, base ``epuck_static``): neighbours 0.15 m
  (``--spacing``) apart on a circle (or ``--shape``), the arena grown to fit, everything else from the base: the
  turn-in-place reference, e-puck wheel saturation in the law and the world, 37 mm bodies that push
  each other apart and the base's safety stage (``--no-safety``: without it, for comparison); starts
  anywhere in the arena, bodies at least the stage's margin apart. Every run is watched for stalls
  (iocs_sim.liveness).

Prints the graphs' depth and fan-in/out, then one row per setting, graph and N: starts, converged
fraction, median and 90th percentile of the convergence tick, the largest final error of the runs
that did not converge, and (epuck) the runs with a contact (smallest body gap <= 1e-6 m), the runs
with every body inside the arena at every tick, the deadlocks (not converged and stalled at the
end) and the farthest body excursion. Run with ``nice -n 10``; figures of a shared machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

from iocs_agent.formation import (
    GRAPHS,
    Formation,
    Phase,
    fan_in,
    fan_out,
    graph_depth,
    mean_walk_depth,
    named_graph,
    placement_order,
)
from iocs_agent.generate import DEFAULT_SPACING, SCENARIOS_DIR, circle_positions, generated_scenario, shape_positions
from iocs_agent.scenario import load_scenario, parse_scenario
from iocs_sim.batch import simulate
from iocs_sim.liveness import LivenessParams
from iocs_sim.world import World

NS = (4, 8, 16, 32, 64)
#: A run whose smallest body gap [m] is at most this had a contact (the world pushes touching bodies apart).
CONTACT_GAP = 1e-6


def graph_table(ns: tuple[int, ...], graphs: list[str], shape: str) -> str:
    """Depth / mean walk depth / fan-in / fan-out of each generator on ``shape`` for every N."""
    lines = [f'graph on a {shape}: depth / mean walk depth / fan-in / fan-out',
             '| graph | ' + ' | '.join(f'N = {n}' for n in ns) + ' |', '|---|' + '---|' * len(ns)]
    for name in graphs:
        cells = []
        for n in ns:
            edges = named_graph(name, shape_positions(shape, n, 0.15))
            cells.append(f'{graph_depth(n, edges)} / {mean_walk_depth(n, edges):.1f} / '
                         f'{fan_in(n, edges)} / {fan_out(n, edges)}')
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def draw_graphs(path: str, n: int = 16) -> None:
    """One picture per generator and shape (circle, grid) for ``n`` agents: arrows from observer to
    observed, agents coloured by their depth (longest chain to the leader)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    shapes = ('circle', 'grid')
    fig, axes = plt.subplots(len(shapes), len(GRAPHS), figsize=(3.2 * len(GRAPHS), 3.7 * len(shapes)))
    for row, shape in enumerate(shapes):
        points = shape_positions(shape, n, 0.15)
        for col, name in enumerate(GRAPHS):
            ax = axes[row, col]
            edges = named_graph(name, points)
            observes: dict[int, list[int]] = {i: [j for a, j in edges if a == i] for i in range(n)}
            level = [0] * n
            for agent in placement_order(n, edges)[1:]:
                level[agent] = 1 + max(level[j] for j in observes[agent])
            for i, j in edges:
                ax.annotate('', xy=points[j], xytext=points[i],
                            arrowprops=dict(arrowstyle='->', color='0.45', lw=0.8, shrinkA=7, shrinkB=7))
            ax.scatter(points[:, 0], points[:, 1], c=level, cmap='viridis', s=160, zorder=3,
                       vmin=0, vmax=max(level), edgecolors='k', linewidths=0.5)
            for i, (x, y) in enumerate(points):
                ax.text(x, y, str(i), ha='center', va='center', fontsize=6, color='w' if level[i] < max(level) / 2
                        else 'k', zorder=4)
            ax.set_title(f'{name}\n{shape}: depth {max(level)}, fan-out {fan_out(n, edges)}', fontsize=9)
            ax.set_aspect('equal')
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f'N = {n}: arrows from observer to observed agent; colour = depth (0: leader)', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run_px(graph: str, n: int, starts: int, ticks: int) -> dict[str, Any]:
    sc = load_scenario(SCENARIOS_DIR / 'paper_static.yaml', ['control.reference=clipped'])
    mpp = sc.metres_per_pixel
    desired = circle_positions(n, 200 * mpp, (320 * mpp, 240 * mpp))
    formation = Formation(n, named_graph(graph, desired), (Phase(0, desired),))
    result = simulate(sc.control, formation, sc.initial.draw(n, rounds=starts), ticks, sc.run.convergence_box)
    return _summary(result, desired, unit=mpp, unit_name='px')


def separated_starts(initial: Any, n: int, rounds: int, separation: float, tries: int = 100_000) -> np.ndarray:
    """Starts (rounds, N, 3) of ``initial.draw``, robots at least ``separation`` [m] apart.

    ``InitialConditions.draw(min_separation=...)`` redraws the whole formation, which cannot place 64
    e-pucks on the 1.6 x 1.2 m table (about 20 close pairs per draw); this keeps its draw and moves
    only the robots that are too close to a new uniform position in the ranges, one at a time.
    """
    poses = initial.draw(n, rounds=rounds)
    rng = np.random.default_rng(initial.seed)
    (x0, x1), (y0, y1) = initial.x_range, initial.y_range
    for r in range(rounds):
        for i in range(1, n):
            for _ in range(tries):
                if np.all(np.hypot(*(poses[r, :i, :2] - poses[r, i, :2]).T) >= separation):
                    break
                poses[r, i, :2] = rng.uniform(x0, x1), rng.uniform(y0, y1)
            else:
                raise ValueError(f'cannot place {n} robots {separation} m apart in the start ranges')
    return poses


def run_epuck(graph: str, n: int, starts: int, ticks: int, shape: str, safety: bool,
              spacing: float = DEFAULT_SPACING) -> dict[str, Any]:
    sc = parse_scenario(generated_scenario(shape, n, graph, 'epuck_static', spacing=spacing), base=SCENARIOS_DIR)
    desired = sc.formation.phases[0].desired
    stage = sc.safety if safety else None
    separation = 2 * sc.body_radius + (stage.margin if stage is not None else 0.0)
    start = separated_starts(sc.initial, n, starts, separation)
    result = simulate(sc.control, sc.formation, start, ticks, sc.run.convergence_box, world=World.of_scenario(sc),
                      safety=stage, liveness_params=LivenessParams())
    out = _summary(result, desired, unit=0.001, unit_name='mm')
    out.update(contact_runs=int(np.sum(result.min_gap <= CONTACT_GAP)),
               inside_runs=int(np.sum(result.body_excursion == 0)),
               deadlocks=int(np.sum(result.deadlocked)), runs=starts,
               excursion=float(result.body_excursion.max()), arena=(sc.arena.width, sc.arena.height))
    return out


def _summary(result: Any, desired: np.ndarray, unit: float, unit_name: str) -> dict[str, Any]:
    ticks = result.converged_tick
    ok = ticks > 0
    error = np.linalg.norm(result.final_poses[..., :2] - desired, axis=-1).max(axis=-1) / unit
    return dict(converged=float(ok.mean()),
                median=float(np.median(ticks[ok])) if ok.any() else None,
                p90=float(np.percentile(ticks[ok], 90)) if ok.any() else None,
                stuck_error=float(error[~ok].max()) if (~ok).any() else None, unit=unit_name)


def job(args: tuple[str, str, int, int, int, str, bool, float]) -> tuple[tuple[str, str, int], dict[str, Any], float]:
    setting, graph, n, starts, ticks, shape, safety, spacing = args
    start = time.monotonic()
    if setting == 'px':
        out = run_px(graph, n, starts, ticks)
    else:
        out = run_epuck(graph, n, starts, ticks, shape, safety, spacing)
    return (setting, graph, n), out, time.monotonic() - start


def fmt(value: float | None, spec: str = '.0f') -> str:
    return '—' if value is None else format(value, spec)


def starts_per_n(default: int, overrides: str) -> dict[int, int]:
    """``'64=8,32=12'`` -> {64: 8, 32: 12}; every other N gets ``default``."""
    table: dict[int, int] = {}
    for item in filter(None, overrides.split(',')):
        n, _, k = item.partition('=')
        table[int(n)] = int(k)
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--ns', default=','.join(map(str, NS)), help='comma-separated N')
    parser.add_argument('--graphs', default=','.join(GRAPHS), help='comma-separated generators')
    parser.add_argument('--settings', default='px,epuck', help='px, epuck or both')
    parser.add_argument('--shape', default='circle', help='shape of the epuck setting (circle, grid, line)')
    parser.add_argument('--starts', type=int, default=20)
    parser.add_argument('--starts-for', default='', help='fewer (or more) starts for some N: e.g. 64=8,32=12')
    parser.add_argument('--no-safety', action='store_true',
                        help='epuck: without the base scenario\'s safety stage (for comparison)')
    parser.add_argument('--spacing', type=float, default=DEFAULT_SPACING, help='epuck: neighbours this far apart [m]')
    parser.add_argument('--ticks', type=int, default=6000)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--figure', default=None, help='only draw the graphs for N = 16 into this PNG')
    args = parser.parse_args()
    if args.figure:
        draw_graphs(args.figure)
        return
    ns = tuple(int(x) for x in args.ns.split(','))
    graphs = args.graphs.split(',')
    settings = args.settings.split(',')
    starts = starts_per_n(args.starts, args.starts_for)
    print(graph_table(ns, graphs, 'circle'))
    if args.shape != 'circle':
        print(graph_table(ns, graphs, args.shape))
    jobs = [(s, g, n, starts.get(n, args.starts), args.ticks, args.shape, not args.no_safety, args.spacing)
            for s in settings for g in graphs for n in ns]
    jobs.sort(key=lambda j: -j[2] * j[3])  # the big ones first, so that the workers finish together
    begin = time.monotonic()
    done = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for future in as_completed([pool.submit(job, j) for j in jobs]):
            key, out, wall = future.result()
            done[key] = (out, wall)
            print(f'[{len(done)}/{len(jobs)} {time.monotonic() - begin:.0f} s] {key}: {out}', file=sys.stderr,
                  flush=True)
    total = time.monotonic() - begin
    for setting in settings:
        if setting == 'epuck':
            stage = 'without the safety stage' if args.no_safety else 'with the base scenario\'s safety stage'
            title = f'{args.shape}, {args.spacing} m spacing, {stage}'
            extra = ' | contact runs | all bodies inside | deadlocks | max body excursion [m] | arena [m]'
        else:
            title, extra = 'circle r = 200 px', ''
        print(f'\n{setting}: {title}, up to {args.ticks} ticks')
        print('| graph | N | starts | converged | median ticks | p90 ticks | worst final error (not converged)'
              f'{extra} | wall [s] |')
        print('|---|---|---|---|---|---|---|' + ('---|' * 5 if extra else '') + '---|')
        for graph in graphs:
            for n in ns:
                out, wall = done[(setting, graph, n)]
                row = (f'| {graph} | {n} | {starts.get(n, args.starts)} | {out["converged"]:.0%} | '
                       f'{fmt(out["median"])} | {fmt(out["p90"])} | '
                       f'{fmt(out["stuck_error"], ".1f")} {out["unit"] if out["stuck_error"] else ""} |')
                if setting == 'epuck':
                    w, h = out['arena']
                    row += (f' {out["contact_runs"]} | {out["inside_runs"]} | {out["deadlocks"]} |'
                            f' {out["excursion"]:.3f} | {w:.2f} x {h:.2f} |')
                print(row + f' {wall:.0f} |')
    print(f'\n{len(jobs)} configurations in {total:.0f} s wall ({args.workers} workers, nice {os.nice(0)}, '
          f'load {os.getloadavg()[0]:.1f}); figures of a shared, loaded machine')


if __name__ == '__main__':
    main()
