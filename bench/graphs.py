#!/usr/bin/env python3
"""Convergence against N for each graph generator (docs/formations.md), in the batch simulator.

Two settings, both with the clipped eq. 21 and the agents' own control law (iocs_sim.batch):

- ``px``: the paper's plane (scenario A's gains, lambda = 1 px, 6 px box, no wheel limits, point
  robots), desired positions on a circle of radius 200 px around (320, 240) px, starts uniform in
  [20, 620] x [20, 460] px (method.md 9).
- ``epuck``: a generated scenario (iocs_agent.generate, base ``epuck_static``): neighbours 0.15 m
  apart on a circle (or ``--shape``), the arena grown to fit, e-puck wheel saturation in the law and
  the world, 37 mm bodies that push each other apart, starts anywhere in the arena at least a body
  diameter apart. Contacts between bodies are counted (there is no safety stage here).

Prints the graphs' depth and fan-in/out, then one row per setting, graph and N: converged
fraction, median and 90th percentile of the convergence tick, the largest final error of the runs
that did not converge, and (epuck) the share of runs with a contact, contact events per run and the
farthest excursion outside the arena. Run with ``nice -n 10``; figures of a shared machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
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
from iocs_agent.generate import SCENARIOS_DIR, circle_positions, generated_scenario, shape_positions
from iocs_agent.scenario import load_scenario, parse_scenario
from iocs_sim.batch import simulate
from iocs_sim.world import World

NS = (4, 8, 16, 32, 64)
#: Two bodies closer than this beyond touching count as in contact [m] (the world separates them exactly).
TOUCH = 1e-4


@dataclass(frozen=True)
class ContactWorld(World):
    """The simulator's world, also counting body contacts per round (a measurement probe).

    The batch simulator drops converged rounds from its arrays; the rounds that stay are found again
    by their poses, which it passes back unchanged.
    """

    rounds: int = 1
    tally: dict[str, Any] = field(default_factory=dict)

    def move(self, poses: Any, v: Any, omega: Any) -> Any:
        out = super().move(poses, v, omega)
        t = self.tally
        if not t:
            t.update(ids=np.arange(self.rounds), touching=None, last=None,
                     events=np.zeros(self.rounds, dtype=int), ever=np.zeros(self.rounds, dtype=bool))
        poses = np.asarray(poses)
        if t['last'] is not None and len(poses) != len(t['last']):
            index = {row.tobytes(): k for k, row in enumerate(t['last'])}
            keep = np.array([index[row.tobytes()] for row in poses])
            t['ids'], t['touching'] = t['ids'][keep], t['touching'][keep]
        n = out.shape[-2]
        first, second = np.triu_indices(n, 1)
        gap = np.linalg.norm(out[..., first, :2] - out[..., second, :2], axis=-1)
        touching = gap < 2 * self.body_radius + TOUCH
        new = touching if t['touching'] is None else touching & ~t['touching']
        t['events'][t['ids']] += new.sum(axis=-1)
        t['ever'][t['ids']] |= touching.any(axis=-1)
        t['touching'], t['last'] = touching, out
        return out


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


def run_epuck(graph: str, n: int, starts: int, ticks: int, shape: str) -> dict[str, Any]:
    sc = parse_scenario(generated_scenario(shape, n, graph, 'epuck_static'), base=SCENARIOS_DIR)
    desired = sc.formation.phases[0].desired
    radius = sc.body_radius
    world = ContactWorld(sc.control.dt, limits=sc.robot, body_radius=radius, arena=sc.arena, rounds=starts)
    start = sc.initial.draw(n, rounds=starts, min_separation=2 * radius)
    result = simulate(sc.control, sc.formation, start, ticks, sc.run.convergence_box, world=world)
    out = _summary(result, desired, unit=0.001, unit_name='mm')
    out.update(contact_runs=float(world.tally['ever'].mean()), contacts=float(world.tally['events'].mean()),
               excursion=float(result.excursion.max()), arena=(sc.arena.width, sc.arena.height))
    return out


def _summary(result: Any, desired: np.ndarray, unit: float, unit_name: str) -> dict[str, Any]:
    ticks = result.converged_tick
    ok = ticks > 0
    error = np.linalg.norm(result.final_poses[..., :2] - desired, axis=-1).max(axis=-1) / unit
    return dict(converged=float(ok.mean()),
                median=float(np.median(ticks[ok])) if ok.any() else None,
                p90=float(np.percentile(ticks[ok], 90)) if ok.any() else None,
                stuck_error=float(error[~ok].max()) if (~ok).any() else None, unit=unit_name)


def job(args: tuple[str, str, int, int, int, str]) -> tuple[tuple[str, str, int], dict[str, Any], float]:
    setting, graph, n, starts, ticks, shape = args
    start = time.monotonic()
    out = run_px(graph, n, starts, ticks) if setting == 'px' else run_epuck(graph, n, starts, ticks, shape)
    return (setting, graph, n), out, time.monotonic() - start


def fmt(value: float | None, spec: str = '.0f') -> str:
    return '—' if value is None else format(value, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--ns', default=','.join(map(str, NS)), help='comma-separated N')
    parser.add_argument('--graphs', default=','.join(GRAPHS), help='comma-separated generators')
    parser.add_argument('--settings', default='px,epuck', help='px, epuck or both')
    parser.add_argument('--shape', default='circle', help='shape of the epuck setting (circle, grid, line)')
    parser.add_argument('--starts', type=int, default=20)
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
    print(graph_table(ns, graphs, 'circle'))
    if args.shape != 'circle':
        print(graph_table(ns, graphs, args.shape))
    jobs = [(s, g, n, args.starts, args.ticks, args.shape) for s in settings for g in graphs for n in ns]
    jobs.sort(key=lambda j: -j[2])  # the big ones first, so that the workers finish together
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
        extra = ' | runs with contact | contacts / run | excursion [m] | arena [m]' if setting == 'epuck' else ''
        shape = 'circle r = 200 px' if setting == 'px' else f'{args.shape}, 0.15 m spacing'
        print(f'\n{setting}: {shape}, {args.starts} starts, {args.ticks} ticks')
        print('| graph | N | converged | median ticks | p90 ticks | worst final error (not converged) '
              f'{extra} | wall [s] |')
        print('|---|---|---|---|---|---|' + ('---|' * 4 if extra else '') + '---|')
        for graph in graphs:
            for n in ns:
                out, wall = done[(setting, graph, n)]
                row = (f'| {graph} | {n} | {out["converged"]:.0%} | {fmt(out["median"])} | {fmt(out["p90"])} | '
                       f'{fmt(out["stuck_error"], ".1f")} {out["unit"] if out["stuck_error"] else ""} |')
                if setting == 'epuck':
                    w, h = out['arena']
                    row += (f' {out["contact_runs"]:.0%} | {out["contacts"]:.1f} | {out["excursion"]:.2f} |'
                            f' {w:.2f} x {h:.2f} |')
                print(row + f' {wall:.0f} |')
    print(f'\n{len(jobs)} configurations in {total:.0f} s wall ({args.workers} workers, nice {os.nice(0)}, '
          f'load {os.getloadavg()[0]:.1f}); figures of a shared, loaded machine')


if __name__ == '__main__':
    main()
