"""The paper's experiments on the batch simulator, as plain functions returning numbers (no ROS).

A: scenario A with and without IOCS, faithful and clipped eq. 21, wheel saturation, and the
near-identity (NID) baseline, over the same random starts. B: the formation switch at tick 300.
C: the lambda sweep, N = 3..6, every lambda from the same start within a round (docs/method.md §5).
Safety: the safety stage on e-puck-like robots (:mod:`iocs_sim.safety_experiment`, docs/safety.md).
A and B also record one example round of some variants (poses of every tick) for the figures, so
that nothing downstream has to simulate. Every length in the returned numbers is in pixels of the
paper's camera plane (``*_px``) or metres (``*_m``) as named; angles in radians; steps are ticks of
the scenario's dt (0.02 s).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from iocs_agent.formation import position_errors
from iocs_agent.geometry import wrap_angle
from iocs_agent.kinematics import WheelLimits
from iocs_agent.law import ControlParams, Reference, Strategy, controlled_point
from iocs_agent.scenario import Scenario, load_scenario
from iocs_agent.units import m_to_px
from iocs_sim.batch import BatchResult, simulate
from iocs_sim.parallel import map_tasks
from iocs_sim.safety_experiment import SafetyConfig, experiment_safety
from iocs_sim.statistics import column_quantiles, median_iqr, summary
from iocs_sim.world import World

FloatArray = NDArray[np.float64]
Progress = Callable[[int], None]

LAMBDAS_PX = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
#: The paper's "about 300 iterations": success is counted by this tick (after the last goal switch),
#: and the example trajectories show this many ticks after it.
CHECK_TICK = 300
#: The readings of the paper's CMAE computed by the sweep (docs/method.md §5), besides the steps.
CMAE_READINGS = ('cmae', 'cmae_aligned', 'cmae_literal', 'heading_record')


@dataclass(frozen=True)
class ReproduceConfig:
    """Sizes and seeds of a reproduction (the defaults are the paper's; ``quick()`` is small)."""

    config_dir: Path
    rounds_a: int = 100
    rounds_b: int = 100
    rounds_c: int = 1000
    ticks: int = 3000
    ns_c: tuple[int, ...] = (3, 4, 5, 6)
    lambdas_px: tuple[float, ...] = LAMBDAS_PX
    seed_a: int = 1
    seed_b: int = 2
    seed_c: int = 3
    nid_offsets_px: tuple[float, ...] = (5.0, 10.0, 20.0)
    workers: int = 2
    c_references: tuple[str, ...] = ('faithful', 'clipped')
    rounds_safety: int = 1000
    ticks_safety: int = 6000
    seed_safety: int = 10
    safety_rows: tuple[str, ...] | None = None  # 'case/variant' of the safety table; None: all

    def quick(self) -> ReproduceConfig:
        small = SafetyConfig(self.config_dir).quick()
        return dataclasses.replace(self, rounds_a=20, rounds_b=10, rounds_c=24, ticks=1500, nid_offsets_px=(10.0,),
                                   c_references=('faithful',), rounds_safety=small.rounds, ticks_safety=small.ticks,
                                   safety_rows=small.rows)

    def scenario(self, name: str, overrides: tuple[str, ...] = ()) -> Scenario:
        return load_scenario(self.config_dir / 'scenarios' / f'{name}.yaml', overrides)


@dataclass
class VariantResult:
    """One control variant over a set of rounds."""

    name: str
    description: str
    converged_tick: list[int]
    success_300: float
    success_ever: float
    steps_median: float | None
    steps_iqr: tuple[float, float] | None
    position_error_px: dict[str, float]  # at convergence, or at the last tick if never
    heading_error_rad: dict[str, float]
    error_at_300_px: dict[str, float]
    error_at_end_px: dict[str, float]
    turning_rad: dict[str, float]  # per agent, until convergence
    centre_error_px: dict[str, float]  # robot centre to its desired position at the end
    left_field: float  # fraction of rounds in which a robot left the arena (the camera's field)
    excursion_px: dict[str, float]
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Variant:
    """A control variant of an experiment: the law's parameters and the robots' wheel limits.

    ``example`` asks for one recorded round of this variant (for the trajectory figures).
    """

    name: str
    description: str
    params: ControlParams
    robot_limits: WheelLimits | None = None
    example: bool = False


@dataclass(frozen=True)
class Example:
    """One recorded round of a variant, for the figures.

    Attributes:
        variant: the variant's name; description: its words.
        scenario: the scenario it ran (formation, arena, metres per pixel, convergence box).
        poses: every pose (ticks + 1, N, 3), world frame [m, rad], headings unwrapped.
    """

    variant: str
    description: str
    scenario: Scenario
    poses: FloatArray


@dataclass
class ExperimentResult:
    """What experiment A or B returns: its scenario, the numbers per variant, the example rounds."""

    scenario: Scenario
    variants: dict[str, VariantResult]
    examples: dict[str, Example]


@dataclass
class Reproduction:
    """Everything one ``iocs reproduce`` computed: the sizes, A, B, and C's per-task dicts."""

    config: ReproduceConfig
    a: ExperimentResult
    b: ExperimentResult
    c: list[dict[str, Any]]
    safety: dict[str, Any] | None = None  # iocs_sim.safety_experiment.summarise


def steps_summary(ticks: NDArray[np.int64]) -> tuple[float | None, tuple[float, float] | None]:
    """Median and IQR of the convergence ticks of the rounds that converged (ticks > 0)."""
    ticks = np.asarray(ticks)
    return median_iqr(ticks[ticks > 0])


def _variant(variant: Variant, sc: Scenario, init: FloatArray, ticks: int) -> tuple[VariantResult, BatchResult]:
    """Run one variant twice: CHECK_TICK ticks for the state then, and up to ``ticks`` ("ever")."""
    params, limits = variant.params, variant.robot_limits
    mpp = sc.metres_per_pixel
    box = sc.run.convergence_box
    desired = sc.formation.desired_at(10**9)
    at_check = simulate(params, sc.formation, init, CHECK_TICK, box, world=World(sc.control.dt, limits),
                        stop_when_converged=False)
    full = simulate(params, sc.formation, init, ticks, box, world=World(sc.control.dt, limits, arena=sc.arena))
    conv = full.converged_tick
    steps, iqr = steps_summary(conv)
    end_poses = np.where(np.isfinite(full.converged_poses), full.converged_poses, full.final_poses)
    points = controlled_point(params, end_poses)
    err_check = position_errors(controlled_point(params, at_check.final_poses), desired)
    err_end = position_errors(controlled_point(params, full.final_poses), desired)
    heading = np.abs(wrap_angle(end_poses[..., 2] - sc.formation.desired_heading))
    with np.errstate(over='ignore', invalid='ignore'):
        result = VariantResult(
            name=variant.name,
            description=variant.description,
            converged_tick=conv.tolist(),
            success_300=float(np.mean((conv > 0) & (conv <= CHECK_TICK))),
            success_ever=float(np.mean(conv > 0)),
            steps_median=steps,
            steps_iqr=iqr,
            position_error_px=summary(m_to_px(position_errors(points, desired), mpp)),
            heading_error_rad=summary(heading),
            error_at_300_px=summary(m_to_px(err_check.max(axis=-1), mpp)),
            error_at_end_px=summary(m_to_px(err_end.max(axis=-1), mpp)),
            turning_rad=summary(full.turning),
            centre_error_px=summary(m_to_px(position_errors(end_poses[..., :2], desired), mpp)),
            left_field=float(np.mean(full.excursion > 0)),
            excursion_px=summary(m_to_px(full.excursion, mpp)),
        )
    return result, full


def _example(variant: Variant, sc: Scenario, seed: int) -> Example:
    """One round of ``variant`` from its own seeded start, every pose recorded (CHECK_TICK ticks)."""
    init = sc.initial.draw(sc.num_agents, rounds=1, seed=seed)
    res = simulate(variant.params, sc.formation, init, CHECK_TICK, sc.run.convergence_box,
                   world=World(sc.control.dt, variant.robot_limits), record=True)
    return Example(variant.name, variant.description, sc, res.poses[:, 0])


def variants_a(cfg: ReproduceConfig, sc: Scenario) -> list[Variant]:
    """The variants of experiment A on scenario ``sc``, in the order of the report."""
    base = sc.control
    limits = sc.robot
    variants = [
        Variant('iocs', 'IOCS, faithful eq. 21 (the paper)', base, example=True),
        Variant('no_iocs', 'without IOCS (psi = 0)', dataclasses.replace(base, iocs=False), example=True),
        Variant('iocs_clipped', 'IOCS, eq. 21 rotation clipped to +-pi/2',
                dataclasses.replace(base, reference=Reference.CLIPPED), example=True),
        Variant('iocs_saturated', 'IOCS, faithful, e-puck wheel saturation',
                dataclasses.replace(base, wheel_limits=limits), limits),
        Variant('iocs_clipped_saturated', 'IOCS, clipped, e-puck wheel saturation',
                dataclasses.replace(base, reference=Reference.CLIPPED, wheel_limits=limits), limits),
    ]
    for offset in cfg.nid_offsets_px:
        variants.append(Variant(f'nid_{offset:g}px', f'near-identity baseline, l = {offset:g} px',
                                dataclasses.replace(base, strategy=Strategy.NID,
                                                    nid_offset=offset * sc.metres_per_pixel)))
    return variants


def variants_b(sc: Scenario) -> list[Variant]:
    """The variants of experiment B on scenario ``sc``."""
    return [
        Variant('iocs', 'IOCS, faithful eq. 21', sc.control),
        Variant('iocs_clipped', 'IOCS, clipped eq. 21', dataclasses.replace(sc.control, reference=Reference.CLIPPED),
                example=True),
    ]


def progress_steps(cfg: ReproduceConfig) -> dict[str, int]:
    """How many times each experiment reports progress (one per variant of A and B, per task of C)."""
    return {'A': len(variants_a(cfg, cfg.scenario('paper_static'))),
            'B': len(variants_b(cfg.scenario('paper_dynamic'))),
            'C': len(sweep_tasks(cfg)),
            'safety': len(safety_config(cfg).tasks())}


def safety_config(cfg: ReproduceConfig) -> SafetyConfig:
    """The safety experiment's sizes in this reproduction."""
    return SafetyConfig(cfg.config_dir, rounds=cfg.rounds_safety, ticks=cfg.ticks_safety, seed=cfg.seed_safety,
                        workers=cfg.workers, rows=cfg.safety_rows)


def experiment_s(cfg: ReproduceConfig, progress: Progress | None = None) -> dict[str, Any]:
    """The safety table (docs/safety.md), one worker task per row."""
    return experiment_safety(safety_config(cfg), progress)


def experiment_a(cfg: ReproduceConfig, progress: Progress | None = None) -> ExperimentResult:
    """Scenario A: IOCS, without IOCS, clipped, saturated, and NID, on the same starts."""
    sc = cfg.scenario('paper_static')
    init = sc.initial.draw(sc.num_agents, rounds=cfg.rounds_a, seed=cfg.seed_a)
    out, examples = {}, {}
    for k, variant in enumerate(variants_a(cfg, sc)):
        out[variant.name], _ = _variant(variant, sc, init, cfg.ticks)
        if variant.example:
            examples[variant.name] = _example(variant, sc, cfg.seed_a)
        if progress:
            progress(k + 1)
    return ExperimentResult(sc, out, examples)


def experiment_b(cfg: ReproduceConfig, progress: Progress | None = None) -> ExperimentResult:
    """Scenario B: convergence before the switch and after it (steps counted from the switch)."""
    sc = cfg.scenario('paper_dynamic')
    init = sc.initial.draw(sc.num_agents, rounds=cfg.rounds_b, seed=cfg.seed_b)
    out, examples = {}, {}
    for k, variant in enumerate(variants_b(sc)):
        result, full = _variant(variant, sc, init, cfg.ticks)
        before = full.phase_ticks[:, 0]
        result.extra = {
            'before_switch_by_300': float(np.mean(before > 0)),
            'before_switch_steps_median': steps_summary(before)[0],
            'after_switch_steps_iqr': steps_summary(full.converged_tick)[1],
        }
        out[variant.name] = result
        if variant.example:
            examples[variant.name] = _example(variant, sc, cfg.seed_b)
        if progress:
            progress(k + 1)
    return ExperimentResult(sc, out, examples)


def sweep_task(args: tuple[str, int, str, tuple[float, ...], int, int, int]) -> dict[str, Any]:
    """One N of the lambda sweep (a worker process): every round with every lambda."""
    config_dir, n, reference, lambdas_px, rounds, ticks, seed = args
    sc = load_scenario(Path(config_dir) / 'scenarios' / f'circle_{n}.yaml', [f'control.reference={reference}'])
    lam = np.asarray(lambdas_px) * sc.metres_per_pixel
    m = len(lam)
    init = np.repeat(sc.initial.draw(n, rounds=rounds, seed=seed + n), m, axis=0)
    res = simulate(sc.control, sc.formation, init, ticks, sc.run.convergence_box, update_step=np.tile(lam, rounds),
                   group_size=m, compare_to_first=True, world=World(sc.control.dt, arena=sc.arena))
    return {'n': n, 'reference': reference, **lambda_metrics(res, rounds, m, sc.control.dt, sc.metres_per_pixel)}


def lambda_metrics(res: BatchResult, rounds: int, m: int, dt: float, mpp: float) -> dict[str, Any]:
    """CMAE readings and convergence steps per (round, lambda), docs/method.md §5; the first lambda is the reference."""
    conv = res.converged_tick.reshape(rounds, m)
    n = res.turning.shape[-1]
    ok = conv > 0
    seconds = np.where(ok, conv * dt, np.nan)[..., None]  # T_j(lambda)
    with np.errstate(invalid='ignore', divide='ignore'):
        mean_rate = res.turning.reshape(rounds, m, n) / seconds  # W_i(lambda), rad/s
        cmae = np.abs(mean_rate[:, :1] - mean_rate).mean(axis=-1)
        aligned = (res.omega_difference.reshape(rounds, m, n) / seconds).mean(axis=-1)
        theta = res.converged_poses[..., 2].reshape(rounds, m, n)
        literal = (np.abs(theta[:, :1] - theta) / seconds).mean(axis=-1)
        heading = (res.heading_difference.reshape(rounds, m, n) / seconds).mean(axis=-1)
    return {
        'converged': ok.mean(axis=0).tolist(),
        'steps': np.where(ok, conv, -1).tolist(),
        'cmae': cmae.tolist(),
        'cmae_aligned': aligned.tolist(),
        'cmae_literal': literal.tolist(),
        'heading_record': heading.tolist(),
        'left_field': (res.excursion.reshape(rounds, m) > 0).mean(axis=0).tolist(),
        'excursion_p90_px': np.percentile(m_to_px(res.excursion.reshape(rounds, m), mpp), 90, axis=0).tolist(),
    }


def sweep_tasks(cfg: ReproduceConfig) -> list[tuple[str, int, str, tuple[float, ...], int, int, int]]:
    """The tasks of the lambda sweep (arguments of :func:`sweep_task`), the largest N first."""
    return [(str(cfg.config_dir), n, ref, cfg.lambdas_px, cfg.rounds_c, cfg.ticks, cfg.seed_c)
            for ref in cfg.c_references for n in sorted(cfg.ns_c, reverse=True)]


def experiment_c(cfg: ReproduceConfig, progress: Progress | None = None) -> list[dict[str, Any]]:
    """The lambda sweep, N x lambda x rounds, with one worker process per task.

    Returns one dict per (reference, N), sorted: :func:`lambda_metrics` plus ``n`` and ``reference``.
    """
    results = map_tasks(sweep_task, sweep_tasks(cfg), cfg.workers, progress)
    return sorted(results, key=lambda r: (r['reference'], r['n']))


def sweep_table(sweep: list[dict[str, Any]], reference: str = 'faithful') -> dict[int, dict[str, Any]]:
    """Per N, for one eq. 21 reference: per-lambda fractions converged and quantiles over rounds.

    Keys per N: ``converged``, ``left_field``, ``excursion_p90_px`` (as the sweep gives them),
    ``steps_median``/``_q1``/``_q3`` (converged rounds only) and ``<reading>_median``/``_q3`` for each
    of :data:`CMAE_READINGS`; every value is a list over lambda.
    """
    out = {}
    for item in sweep:
        if item['reference'] != reference:
            continue
        steps = np.array(item['steps'], dtype=float)
        steps[steps < 0] = np.nan
        row = {'converged': item['converged'], 'left_field': item['left_field'],
               'excursion_p90_px': item['excursion_p90_px']}
        quantiles = column_quantiles(steps)
        row['steps_median'] = quantiles['median']
        row['steps_q1'] = quantiles['q1']
        row['steps_q3'] = quantiles['q3']
        for key in CMAE_READINGS:
            quantiles = column_quantiles(item[key])
            row[f'{key}_median'] = quantiles['median']
            row[f'{key}_q3'] = quantiles['q3']
        out[item['n']] = row
    return out
