"""Generated formations for any N: circle, grid and line goals that fit an arena, as scenario files.

Pure (numpy and YAML, no ROS). Positions are in metres; agents are numbered in placement order:
the leader (agent 0) first, then by distance from the leader's desired position, so that the
geometric graph generators of :mod:`iocs_agent.formation` place agent i after agents 0..i-1 and
agent 1 is the first follower. :func:`generated_scenario` builds the mapping of a scenario file
(the structure of ``config/scenarios/*.yaml``, loadable by :func:`iocs_agent.scenario.parse_scenario`)
from a shape, N, a graph name and a base scenario that gives everything else (gains, robot,
control variant, run settings). Command line::

    python -m iocs_agent.generate circle 16 --graph layered_tree --base epuck_static -o my_circle_16.yaml
"""

from __future__ import annotations

import argparse
import copy
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from iocs_agent.formation import GRAPHS, named_graph, placement_by_distance
from iocs_agent.scenario import load_raw, parse_scenario

FloatArray = NDArray[np.float64]

#: Generated shapes.
SHAPES = ('circle', 'grid', 'line')
#: The shipped scenarios (``config/scenarios`` of the repository), where a base given by name is looked up.
SCENARIOS_DIR = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
#: Default distance between neighbouring desired positions [m]: two e-puck bodies (74 mm) with room
#: for both robots to sit anywhere in their convergence boxes (see :func:`min_spacing`) and a margin
#: for a safety stage that keeps bodies apart.
DEFAULT_SPACING = 0.15
#: Free floor between a body at a desired position and the arena's edge [m].
WALL_MARGIN = 0.05


def min_spacing(body_radius: float, convergence_box: float) -> float:
    """Closest two desired positions may be [m] so that two converged robots cannot touch.

    Each robot may sit anywhere in its per-axis box of half width ``convergence_box`` [m], so
    two robots come closer than their desired positions by up to twice the box's half diagonal.
    """
    return 2.0 * body_radius + 2.0 * math.sqrt(2.0) * convergence_box


def circle_radius(num_agents: int, spacing: float) -> float:
    """Radius [m] of the circle on which neighbouring agents are ``spacing`` [m] apart (chord)."""
    if num_agents < 2:
        return 0.0
    return spacing / (2.0 * math.sin(math.pi / num_agents))


def circle_positions(num_agents: int, radius: float, centre: ArrayLike = (0.0, 0.0)) -> FloatArray:
    """N points on a circle (N, 2) [m], the leader on top: angle pi/2 + 2 pi k / N as the paper's
    scenario C, then renumbered from the leader (:func:`numbered_from_leader`)."""
    angles = 0.5 * np.pi + 2.0 * np.pi * np.arange(num_agents) / max(num_agents, 1)
    points = np.asarray(centre, dtype=float) + radius * np.stack((np.cos(angles), np.sin(angles)), axis=1)
    return numbered_from_leader(points, 0)


def grid_positions(num_agents: int, spacing: float, centre: ArrayLike = (0.0, 0.0), aspect: float = 1.0) -> FloatArray:
    """N points (N, 2) [m] on a grid of ``spacing`` about ``aspect`` (width / height) wide:
    ceil(sqrt(N aspect)) columns, the last row centred; the leader is the point nearest the centre
    (the others are then at most about sqrt(N) / 2 spacings from it)."""
    if not math.isfinite(aspect) or aspect <= 0:
        raise ValueError(f'aspect must be a positive finite number, got {aspect!r}')
    cols = max(1, min(num_agents, math.ceil(math.sqrt(num_agents * aspect))))
    rows = math.ceil(num_agents / cols)
    points = []
    for r in range(rows):
        in_row = min(cols, num_agents - r * cols)
        for c in range(in_row):
            points.append(((c - 0.5 * (in_row - 1)) * spacing, (0.5 * (rows - 1) - r) * spacing))
    points_array = np.asarray(centre, dtype=float) + np.array(points, dtype=float).reshape(-1, 2)
    return numbered_from_leader(points_array, _nearest(points_array, np.asarray(centre, dtype=float)))


def line_positions(num_agents: int, spacing: float, centre: ArrayLike = (0.0, 0.0)) -> FloatArray:
    """N points (N, 2) [m] on a horizontal line of ``spacing``, the leader in the middle."""
    x = (np.arange(num_agents) - 0.5 * (num_agents - 1)) * spacing
    points = np.asarray(centre, dtype=float) + np.stack((x, np.zeros_like(x)), axis=1)
    return numbered_from_leader(points, _nearest(points, np.asarray(centre, dtype=float)))


def shape_positions(shape: str, num_agents: int, spacing: float, centre: ArrayLike = (0.0, 0.0),
                    aspect: float = 1.0) -> FloatArray:
    """Desired positions (N, 2) [m] of ``shape`` (one of :data:`SHAPES`) with neighbours ``spacing`` apart
    (a grid about ``aspect`` = width / height wide)."""
    if shape not in SHAPES:
        raise ValueError(f'unknown shape {shape!r} (known: {", ".join(SHAPES)})')
    if not isinstance(num_agents, int) or num_agents < 1:
        raise ValueError(f'the number of agents must be a positive integer, got {num_agents!r}')
    if not math.isfinite(spacing) or spacing <= 0:
        raise ValueError(f'spacing must be a positive finite number, got {spacing!r}')
    if shape == 'circle':
        return circle_positions(num_agents, circle_radius(num_agents, spacing), centre)
    if shape == 'grid':
        return grid_positions(num_agents, spacing, centre, aspect)
    return line_positions(num_agents, spacing, centre)


def numbered_from_leader(points: ArrayLike, leader: int) -> FloatArray:
    """``points`` (N, 2) reordered: ``leader`` first, then by distance from it
    (:func:`iocs_agent.formation.placement_by_distance`; ties keep the original order)."""
    points = np.asarray(points, dtype=float)
    points = points[[leader, *(i for i in range(len(points)) if i != leader)]]
    return points[list(placement_by_distance(points))]


def smallest_gap(points: ArrayLike) -> float:
    """Smallest distance between two of the points (N, 2); inf for fewer than two."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return math.inf
    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
    return float(gaps[np.triu_indices(len(points), 1)].min())


def required_arena(points: ArrayLike, clearance: float) -> tuple[float, float]:
    """Width and height [m] of the smallest arena that holds the points with ``clearance`` [m] to every edge."""
    points = np.asarray(points, dtype=float)
    extent = points.max(axis=0) - points.min(axis=0)
    return float(extent[0] + 2 * clearance), float(extent[1] + 2 * clearance)


def fits(points: ArrayLike, width: float, height: float, clearance: float) -> bool:
    """Whether every point is at least ``clearance`` [m] inside the arena ``[0, width] x [0, height]``."""
    points = np.asarray(points, dtype=float)
    return bool(np.all(points >= clearance - 1e-9) and np.all(points[:, 0] <= width - clearance + 1e-9)
                and np.all(points[:, 1] <= height - clearance + 1e-9))


def generated_scenario(
    shape: str,
    num_agents: int,
    graph: str = 'layered_tree',
    base: str | Path | Mapping[str, Any] = 'epuck_static',
    *,
    spacing: float = DEFAULT_SPACING,
    arena: str | tuple[float, float] = 'fit',
    name: str | None = None,
    scenarios_dir: Path = SCENARIOS_DIR,
    folder: str | Path | None = None,
) -> dict[str, Any]:
    """A scenario mapping for N agents in a generated shape, everything else from ``base``.

    The result has the structure of ``config/scenarios/*.yaml``; lengths are written in the base's
    ``units`` (pixels are converted with its ``metres_per_pixel``), the graph as explicit edges.
    Included files of the base (``gains: ../gains/table1.yaml``) are pointed at from ``folder``, so
    parse the result with ``parse_scenario(mapping, base=folder)`` or write it into ``folder``.

    Args:
        shape: ``circle``, ``grid`` or ``line`` (:data:`SHAPES`).
        num_agents: N >= 1.
        graph: a generator of :data:`iocs_agent.formation.GRAPHS`.
        base: a scenario mapping, a YAML path, or the name of a file in ``scenarios_dir``.
        spacing: distance between neighbouring desired positions [m]; at least :func:`min_spacing`
            of the base's robot and convergence box.
        arena: ``'fit'``: the base's arena, grown where the formation needs more room; ``'base'``:
            the base's arena, refused if too small; or ``(width, height)`` [m].
        name: the scenario's name; default ``<shape>_<N>_<graph>``.
        scenarios_dir: where a base given by name is looked up.
        folder: where the result will live (included paths are made relative to it); default: the
            base's folder.

    Raises:
        ValueError: unknown shape or graph, a spacing closer than two robots allow, or an arena the
            formation does not fit in (the message gives the arena it needs).
    """
    if graph not in GRAPHS:
        raise ValueError(f'unknown graph {graph!r} (known: {", ".join(GRAPHS)})')
    raw, base_dir = _base_mapping(base, scenarios_dir)
    checked = parse_scenario(raw, source=str(base_dir / f'{raw.get("name", "base")}.yaml'), base=base_dir)
    scale = checked.metres_per_pixel if raw['units'] == 'px' else 1.0
    closest = min_spacing(checked.body_radius, checked.run.convergence_box)
    if spacing < closest - 1e-12:
        raise ValueError(f'spacing {spacing} m is below {closest:.3f} m: two robots of radius {checked.body_radius} m '
                         f'could touch inside their {checked.run.convergence_box} m convergence boxes')
    clearance = checked.body_radius + WALL_MARGIN
    points = shape_positions(shape, num_agents, spacing, aspect=checked.arena.width / checked.arena.height)
    need_w, need_h = required_arena(points, clearance)
    if arena == 'fit':
        width, height = max(checked.arena.width, need_w), max(checked.arena.height, need_h)
    elif arena == 'base':
        width, height = checked.arena.width, checked.arena.height
    elif isinstance(arena, tuple) and len(arena) == 2:
        width, height = float(arena[0]), float(arena[1])
    else:
        raise ValueError(f"arena must be 'fit', 'base' or (width, height), got {arena!r}")
    if need_w > width + 1e-9 or need_h > height + 1e-9:
        raise ValueError(f'a {shape} of {num_agents} agents {spacing} m apart needs an arena of at least '
                         f'{need_w:.2f} x {need_h:.2f} m (bodies {clearance:.3f} m from the edges), '
                         f'not {width:.2f} x {height:.2f} m')
    centre = np.array([0.5 * width, 0.5 * height])
    points = points - 0.5 * (points.max(axis=0) + points.min(axis=0)) + centre
    edges = named_graph(graph, points)

    def out(value: float) -> float:
        return round(float(value) / scale, 9)

    result = copy.deepcopy(dict(raw))
    result['name'] = name or f'{shape}_{num_agents}_{graph}'
    result['description'] = (f'{num_agents} agents on a {shape}, {spacing} m apart, graph {graph} '
                             f'(generated by iocs_agent.generate from {raw.get("name", "a base scenario")}).')
    result['agents'] = num_agents
    result['phases'] = [{'start_tick': 0, 'desired': [[out(x), out(y)] for x, y in points]}]
    result['graph'] = {'edges': [[i, j] for i, j in edges]}
    result['arena'] = {**dict(raw['arena']), 'width': out(width), 'height': out(height)}
    initial = {k: v for k, v in dict(raw.get('initial', {})).items() if k != 'poses'}
    initial['x_range'] = [out(checked.body_radius), out(width - checked.body_radius)]
    initial['y_range'] = [out(checked.body_radius), out(height - checked.body_radius)]
    result['initial'] = initial
    target = Path(folder) if folder is not None else base_dir
    for key in ('gains', 'robot'):
        if isinstance(result.get(key), str) and not Path(result[key]).is_absolute():
            result[key] = os.path.relpath((base_dir / result[key]).resolve(), target.resolve())
    return result


def write_scenario(mapping: Mapping[str, Any], path: str | Path) -> Path:
    """Write a generated scenario mapping as YAML (leaf lists on one line), with a header comment."""
    path = Path(path)
    header = (f'# {mapping.get("description", "")}\n'
              '# Generated by iocs_agent.generate (docs/formations.md); edit the generator, not this file.\n')
    path.write_text(header + yaml.safe_dump(dict(mapping), sort_keys=False, default_flow_style=None, width=120))
    return path


def _base_mapping(base: str | Path | Mapping[str, Any], scenarios_dir: Path) -> tuple[dict[str, Any], Path]:
    """The base scenario's raw mapping and the folder its included files resolve against."""
    if isinstance(base, Mapping):
        return copy.deepcopy(dict(base)), scenarios_dir
    path = Path(base)
    if not path.exists() and path.suffix not in ('.yaml', '.yml') and len(path.parts) == 1:
        path = scenarios_dir / f'{base}.yaml'
    return load_raw(path), path.parent


def _nearest(points: FloatArray, target: FloatArray) -> int:
    """Index of the point nearest ``target`` (the first of equally near ones, up to rounding)."""
    distance = np.linalg.norm(points - target, axis=1)
    return int(np.flatnonzero(distance <= distance.min() + 1e-9 * max(float(distance.max()), 1e-300))[0])


def main(argv: list[str] | None = None) -> None:
    """Write a generated scenario file (see the module docstring)."""
    parser = argparse.ArgumentParser(description='Write a scenario for N agents in a generated formation.')
    parser.add_argument('shape', choices=SHAPES)
    parser.add_argument('agents', type=int)
    parser.add_argument('--graph', default='layered_tree', choices=list(GRAPHS))
    parser.add_argument('--base', default='epuck_static',
                        help='base scenario: a YAML path or a name in config/scenarios')
    parser.add_argument('--spacing', type=float, default=DEFAULT_SPACING, help='m between neighbours')
    parser.add_argument('--name', default=None)
    parser.add_argument('-o', '--output', required=True, help='YAML file to write')
    args = parser.parse_args(argv)
    try:
        mapping = generated_scenario(args.shape, args.agents, args.graph, args.base, spacing=args.spacing,
                                     name=args.name, folder=Path(args.output).parent)
    except ValueError as exc:
        parser.exit(2, f'iocs generate: {exc}\n')
    print(write_scenario(mapping, args.output))


if __name__ == '__main__':
    main()
