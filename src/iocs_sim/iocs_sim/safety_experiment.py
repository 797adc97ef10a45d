"""The safety experiment of ``iocs reproduce``: the safety stage on e-puck-like robots (no ROS).

E-puck wheel limits (the agents saturate their commands and so do the robots), 37 mm bodies that
push each other apart, starts inside the arena at least a body diameter plus the margin apart; N = 4
(``epuck_static``) and N = 6 (``epuck_circle_6``), the same starts for every variant, up to 6000
ticks; and the paper's scenario A without wheel limits, with and without the stage. Every variant
is one row of :data:`VARIANTS`; the numbers come back as plain dicts (SI units, ticks of 0.02 s).
See docs/safety.md for the method and the table.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from iocs_agent.geometry import wrap_angle
from iocs_agent.safety import SafetyParams
from iocs_agent.scenario import load_scenario
from iocs_sim.batch import BatchResult, simulate
from iocs_sim.formatting import number
from iocs_sim.liveness import LivenessParams
from iocs_sim.parallel import map_tasks
from iocs_sim.world import World

Progress = Callable[[int], None]

#: The stage as recommended for the e-puck scenarios: the defaults (docs/safety.md, "Selecting it").
RECOMMENDED = SafetyParams(kind='barrier')
#: Starts keep at least this gap between two bodies [m] (the same starts for every variant and parameter).
START_GAP = 0.01
#: A gap at or below this [m] counts as contact (the world pushes touching bodies to a gap of 0).
CONTACT_GAP = 1e-6
LIVENESS = LivenessParams()


@dataclass(frozen=True)
class Variant:
    """One row of the table: the reference generator and whether (and how) the stage runs."""

    name: str
    description: str
    reference: str
    safety: SafetyParams | None


VARIANTS: dict[str, tuple[Variant, ...]] = {
    'epuck': (
        Variant('unsafe_clipped', 'clipped eq. 21, no safety stage', 'clipped', None),
        Variant('barrier', 'clipped eq. 21 + barrier', 'clipped', RECOMMENDED),
        Variant('barrier_turn_in_place', 'turn in place + barrier', 'turn_in_place', RECOMMENDED),
        Variant('turn_in_place', 'turn in place, no safety stage', 'turn_in_place', None),
        Variant('barrier_turn_in_place_no_tie', 'turn in place + barrier without the right-hand bias',
                'turn_in_place', dataclasses.replace(RECOMMENDED, right_hand_bias=0.0)),
        Variant('barrier_turn_in_place_no_escape', 'turn in place + barrier without escapes',
                'turn_in_place', dataclasses.replace(RECOMMENDED, escape_after=0.0)),
        Variant('unsafe_faithful', 'faithful eq. 21, no safety stage', 'faithful', None),
    ),
    'paper': (
        Variant('unsafe', 'faithful eq. 21, no safety stage (the paper)', 'faithful', None),
        Variant('barrier', 'faithful eq. 21 + barrier', 'faithful', RECOMMENDED),
        Variant('barrier_turn_in_place', 'turn in place + barrier', 'turn_in_place', RECOMMENDED),
        Variant('turn_in_place', 'turn in place, no safety stage', 'turn_in_place', None),
    ),
}

#: (key, scenario file, title, variant set, wheel limits): the cases of the table.
CASES = (
    ('n4', 'epuck_static', 'N = 4 (epuck_static), e-puck limits', 'epuck', True),
    ('n6', 'epuck_circle_6', 'N = 6 (epuck_circle_6), e-puck limits', 'epuck', True),
    ('paper_a', 'paper_static', "paper's scenario A, no wheel limits", 'paper', False),
)


@dataclass(frozen=True)
class SafetyConfig:
    """Sizes and seed of the safety experiment (``quick()``: small, seconds)."""

    config_dir: Path
    rounds: int = 1000
    ticks: int = 6000
    seed: int = 10
    workers: int = 2
    cases: tuple[str, ...] = ('n4', 'n6', 'paper_a')
    rows: tuple[str, ...] | None = None  # 'case/variant' names to run; None: every variant of every case

    def quick(self) -> SafetyConfig:
        return dataclasses.replace(self, rounds=4, ticks=1200, cases=('n4', 'paper_a'),
                                   rows=('n4/unsafe_clipped', 'n4/barrier', 'n4/barrier_turn_in_place',
                                         'paper_a/unsafe', 'paper_a/barrier_turn_in_place'))

    def tasks(self) -> list[tuple[str, str, str, int, int, int]]:
        """(config dir, case, variant, rounds, ticks, seed) for every row, the slowest first (for the pool)."""
        out = []
        for key, _, _, kind, _ in CASES:
            if key not in self.cases:
                continue
            for variant in VARIANTS[kind]:
                if self.rows is None or f'{key}/{variant.name}' in self.rows:
                    out.append((str(self.config_dir), key, variant.name, self.rounds, self.ticks, self.seed))
        slow = ('barrier', 'barrier_turn_in_place_no_escape', 'barrier_turn_in_place', 'barrier_turn_in_place_no_tie',
                'unsafe_faithful')
        return sorted(out, key=lambda t: (t[2] not in slow, slow.index(t[2]) if t[2] in slow else 0, t[1] != 'n6'))


def _case(key: str) -> tuple[str, str, str, bool]:
    for case in CASES:
        if case[0] == key:
            return case[1:]
    raise ValueError(f'unknown case {key!r}')


def _variant(kind: str, name: str) -> Variant:
    for variant in VARIANTS[kind]:
        if variant.name == name:
            return variant
    raise ValueError(f'unknown variant {name!r} of {kind}')


def starts(config_dir: str | Path, key: str, rounds: int, seed: int) -> np.ndarray:
    """The initial poses of a case (rounds, N, 3): inside the arena, a body diameter plus the margin apart."""
    scenario, _, _, _ = _case(key)
    sc = load_scenario(Path(config_dir) / 'scenarios' / f'{scenario}.yaml')
    separation = 2.0 * sc.body_radius + START_GAP
    return sc.initial.draw(sc.num_agents, rounds=rounds, seed=seed + sc.num_agents, min_separation=separation)


def run_task(task: tuple[str, str, str, int, int, int]) -> dict[str, Any]:
    """One row (a worker process): every start of a case with one variant."""
    import time

    config_dir, key, name, rounds, ticks, seed = task
    scenario, title, kind, limited = _case(key)
    variant = _variant(kind, name)
    sc = load_scenario(Path(config_dir) / 'scenarios' / f'{scenario}.yaml', [f'control.reference={variant.reference}'])
    params = sc.control if limited else dataclasses.replace(sc.control, wheel_limits=None)
    world = World(sc.control.dt, limits=sc.robot if limited else None, body_radius=sc.body_radius, arena=sc.arena)
    init = starts(config_dir, key, rounds, seed)
    began = time.process_time()
    res = simulate(params, sc.formation, init, ticks, sc.run.convergence_box, world=world, safety=variant.safety,
                   liveness_params=LIVENESS)
    seconds = time.process_time() - began
    return {'case': key, 'title': title, 'variant': name, 'description': variant.description,
            'safety': None if variant.safety is None else params_dict(variant.safety),
            **row_metrics(res, sc.formation.desired_heading, sc.control.dt), 'cpu_seconds': seconds}


def params_dict(params: SafetyParams) -> dict[str, Any]:
    """The stage's parameters as plain values (enums as their names in the scenario file)."""
    return {k: getattr(v, 'value', v) for k, v in dataclasses.asdict(params).items()}


def row_metrics(res: BatchResult, desired_heading: float, dt: float) -> dict[str, Any]:
    """The table's numbers of one batch (SI; ticks)."""
    conv = res.converged_tick
    ok = conv > 0
    heading = np.abs(wrap_angle(res.converged_poses[ok][..., 2] - desired_heading))
    gaps = res.min_gap
    return {
        'rounds': int(len(conv)),
        'converged': float(np.mean(ok)),
        'steps_median': float(np.median(conv[ok])) if ok.any() else None,
        'steps_iqr': [float(np.percentile(conv[ok], 25)), float(np.percentile(conv[ok], 75))] if ok.any() else None,
        'inside': float(np.mean(res.body_excursion == 0)),
        'excursion_m': {'p50': float(np.percentile(res.body_excursion, 50)),
                        'p90': float(np.percentile(res.body_excursion, 90)), 'max': float(res.body_excursion.max())},
        'contact_runs': int(np.sum(gaps <= CONTACT_GAP)),
        'min_gap_m': {'min': float(gaps.min()), 'p1': float(np.percentile(gaps, 1)),
                      'median': float(np.median(gaps))},
        'deadlocks': int(np.sum(res.deadlocked)),
        'stalls': int(np.sum(res.first_stall >= 0)),
        'escapes_per_run': None if res.escapes is None else float(np.mean(res.escapes)),
        'braked_fraction': None if res.braked is None else float(res.braked.sum() / max(1, res.ticks.sum()
                                                                                      * res.turning.shape[-1])),
        'turning_rad_median': float(np.median(res.turning)),
        'heading_error_rad_median': float(np.median(heading)) if heading.size else None,
        'seconds_simulated': float(res.ticks.sum() * dt),
    }


def experiment_safety(cfg: SafetyConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Every row of the table, with worker processes like experiment C; returns per case its rows."""
    return summarise(map_tasks(run_task, cfg.tasks(), cfg.workers, progress), cfg)


def summarise(rows: list[dict[str, Any]], cfg: SafetyConfig) -> dict[str, Any]:
    """Rows grouped by case in the order of :data:`VARIANTS`, with the ratio of medians to the case's
    unsafe reference (its first variant) and the issue's targets checked for every barrier row."""
    config = {'rounds': cfg.rounds, 'ticks': cfg.ticks, 'seed': cfg.seed, 'contact_gap_m': CONTACT_GAP,
              'start_gap_m': START_GAP, 'liveness': dataclasses.asdict(LIVENESS),
              'recommended': params_dict(RECOMMENDED)}
    out: dict[str, Any] = {'config': config, 'cases': {}}
    for key, scenario, title, kind, _ in CASES:
        mine = {r['variant']: r for r in rows if r['case'] == key}
        if not mine:
            continue
        ordered = [mine[v.name] for v in VARIANTS[kind] if v.name in mine]
        reference = ordered[0]['steps_median'] if ordered[0]['variant'] == VARIANTS[kind][0].name else None
        for row in ordered:
            median = row['steps_median']
            row['ratio_to_unsafe'] = None if reference is None or median is None else median / reference
            if row['safety'] is not None:
                row['targets'] = {
                    'converged >= 99 %': row['converged'] >= 0.99,
                    'inside 100 %': row['inside'] == 1.0,
                    'no contact': row['contact_runs'] == 0,
                    'median <= 1.2 x unsafe': row['ratio_to_unsafe'] is not None and row['ratio_to_unsafe'] <= 1.2,
                }
        out['cases'][key] = {'scenario': scenario, 'title': title, 'rows': ordered}
    return out


def markdown(data: dict[str, Any]) -> list[str]:
    """The report's safety section."""
    cfg = data['config']
    rec = cfg['recommended']
    lines = [
        '## Safety: barrier certificates on e-puck-like robots (issue 10)',
        '',
        f'Batch simulator, {cfg["rounds"]} random starts per case (the same for every variant), up to '
        f'{cfg["ticks"]} ticks; 37 mm bodies that push each other apart; starts inside the arena, bodies at least '
        f'{cfg["start_gap_m"] * 1000:.0f} mm apart. Stage: control barrier functions on the point '
        f'{rec["projection_distance"] * 1000:.0f} mm ahead of the axle, margin {rec["margin"] * 1000:.0f} mm, '
        f'walls on the {rec["walls"]}, gain {rec["gain"]:g} /s, sensing radius {rec["sensing_radius"]:g} m, '
        f'right-hand bias {rec["right_hand_bias"]:g}, a robot held still for {rec["escape_after"]:g} s escapes '
        f'along its nearest constraint for {rec["escape_for"]:g} s (docs/safety.md). "inside": every body inside '
        f'the arena at every tick; "contact": runs in which two bodies touched '
        f'(gap <= {cfg["contact_gap_m"] * 1e6:.0f} um); '
        f'"deadlocks": runs not converged and stalled at the end (no progress of the worst error by '
        f'{cfg["liveness"]["progress"] * 1000:.0f} mm and no robot moving {cfg["liveness"]["still"] * 1000:.0f} mm '
        f'for {cfg["liveness"]["window"]:g} s), in brackets runs stalled at some time; ratio: median ticks against '
        'the unsafe variant of the same case.',
        '',
    ]
    for case in data['cases'].values():
        lines += [f'### {case["title"]}', '',
                  '| variant | converged | inside | contact runs | deadlocks (stalls) | escapes / run | '
                  'median ticks [IQR] | ratio | excursion p90 [m] | min gap [mm] | turning [rad] | '
                  'heading error [rad] | targets |',
                  '|' + '---|' * 13]
        for r in case['rows']:
            iqr = f' [{r["steps_iqr"][0]:.0f}-{r["steps_iqr"][1]:.0f}]' if r['steps_iqr'] else ''
            median = '-' if r['steps_median'] is None else f'{r["steps_median"]:.0f}'
            ratio = '-' if r['ratio_to_unsafe'] is None else f'{r["ratio_to_unsafe"]:.2f}'
            escapes = '-' if r.get('escapes_per_run') is None else f'{r["escapes_per_run"]:.2f}'
            targets = '-'
            if 'targets' in r:
                missed = [k for k, ok in r['targets'].items() if not ok]
                targets = 'all met' if not missed else 'missed: ' + ', '.join(missed)
            lines.append(
                f'| {r["description"]} | {100 * r["converged"]:.1f} % | {100 * r["inside"]:.1f} % | '
                f'{r["contact_runs"]} | {r["deadlocks"]} ({r["stalls"]}) | {escapes} | {median}{iqr} | {ratio} | '
                f'{r["excursion_m"]["p90"]:.3f} | {r["min_gap_m"]["min"] * 1000:.1f} | '
                f'{r["turning_rad_median"]:.1f} | {number(r["heading_error_rad_median"], 2)} | {targets} |')
        lines.append('')
    return lines
