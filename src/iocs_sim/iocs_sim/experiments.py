"""The paper's experiments on the batch simulator, as plain functions returning numbers (no ROS).

A: scenario A with and without IOCS, faithful and clipped eq. 21, wheel saturation, and the
near-identity (NID) baseline, over the same random starts. B: the formation switch at tick 300.
C: the lambda sweep, N = 3..6, every lambda from the same start within a round (method.md 5).
Every length in the returned numbers is in pixels of the paper's camera plane (``*_px``) or metres
(``*_m``) as named; angles in radians; steps are ticks of dt = 0.02 s.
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
from iocs_agent.law import ControlParams, Reference, Strategy, controlled_point
from iocs_agent.scenario import Scenario, load_scenario
from iocs_agent.units import m_to_px
from iocs_sim.batch import BatchResult, simulate
from iocs_sim.world import World

FloatArray = NDArray[np.float64]
Progress = Callable[[int], None]

LAMBDAS_PX = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)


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

    def quick(self) -> ReproduceConfig:
        return dataclasses.replace(self, rounds_a=20, rounds_b=10, rounds_c=24, ticks=1500, nid_offsets_px=(10.0,),
                                   c_references=('faithful',))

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
    left_field: float  # fraction of rounds in which a robot left the 640x480 field
    excursion_px: dict[str, float]
    extra: dict[str, Any] = field(default_factory=dict)


def _stats(values: FloatArray) -> dict[str, float]:
    values = np.asarray(values, dtype=float).ravel()
    values = values[np.isfinite(values)]
    if not len(values):
        return {'median': float('nan'), 'p90': float('nan'), 'max': float('nan'), 'n': 0}
    return {'median': float(np.median(values)), 'p90': float(np.percentile(values, 90)),
            'max': float(np.max(values)), 'n': int(len(values))}


def steps_summary(ticks: NDArray[np.int64]) -> tuple[float | None, tuple[float, float] | None]:
    done = ticks[ticks > 0]
    if not len(done):
        return None, None
    return float(np.median(done)), (float(np.percentile(done, 25)), float(np.percentile(done, 75)))


def _variant(name: str, description: str, sc: Scenario, params: ControlParams, init: FloatArray,
             ticks: int, limits: Any = None) -> tuple[VariantResult, BatchResult]:
    """Run one variant twice: 300 ticks for the state at 300, then up to ``ticks`` ("ever")."""
    mpp = sc.metres_per_pixel
    box = sc.run.convergence_box
    desired = sc.formation.desired_at(10**9)
    at_300 = simulate(params, sc.formation, init, 300, box, world=World(sc.control.dt, limits),
                      stop_when_converged=False)
    full = simulate(params, sc.formation, init, ticks, box, world=World(sc.control.dt, limits, arena=sc.arena))
    conv = full.converged_tick
    steps, iqr = steps_summary(conv)
    end_poses = np.where(np.isfinite(full.converged_poses), full.converged_poses, full.final_poses)
    points = controlled_point(params, end_poses)
    err300 = position_errors(controlled_point(params, at_300.final_poses), sc.formation.desired_at(300))
    err_end = position_errors(controlled_point(params, full.final_poses), desired)
    heading = np.abs(wrap_angle(end_poses[..., 2] - sc.formation.desired_heading))
    with np.errstate(over='ignore', invalid='ignore'):
        result = VariantResult(
            name=name,
            description=description,
            converged_tick=conv.tolist(),
            success_300=float(np.mean((conv > 0) & (conv <= 300))),
            success_ever=float(np.mean(conv > 0)),
            steps_median=steps,
            steps_iqr=iqr,
            position_error_px=_stats(m_to_px(position_errors(points, desired), mpp)),
            heading_error_rad=_stats(heading),
            error_at_300_px=_stats(m_to_px(err300.max(axis=-1), mpp)),
            error_at_end_px=_stats(m_to_px(err_end.max(axis=-1), mpp)),
            turning_rad=_stats(full.turning),
            centre_error_px=_stats(m_to_px(position_errors(end_poses[..., :2], desired), mpp)),
            left_field=float(np.mean(full.excursion > 0)),
            excursion_px=_stats(m_to_px(full.excursion, mpp)),
        )
    return result, full


def experiment_a(cfg: ReproduceConfig, progress: Progress | None = None) -> dict[str, VariantResult]:
    """Scenario A: IOCS, without IOCS, clipped, saturated, and NID, on the same starts."""
    sc = cfg.scenario('paper_static')
    init = sc.initial.draw(sc.num_agents, rounds=cfg.rounds_a, seed=cfg.seed_a)
    base = sc.control
    limits = sc.robot
    mpp = sc.metres_per_pixel
    variants: list[tuple[str, str, ControlParams, Any]] = [
        ('iocs', 'IOCS, faithful eq. 21 (the paper)', base, None),
        ('no_iocs', 'without IOCS (psi = 0)', dataclasses.replace(base, iocs=False), None),
        ('iocs_clipped', 'IOCS, eq. 21 rotation clipped to +-pi/2',
         dataclasses.replace(base, reference=Reference.CLIPPED), None),
        ('iocs_saturated', 'IOCS, faithful, e-puck wheel saturation', dataclasses.replace(base, wheel_limits=limits),
         limits),
        ('iocs_clipped_saturated', 'IOCS, clipped, e-puck wheel saturation',
         dataclasses.replace(base, reference=Reference.CLIPPED, wheel_limits=limits), limits),
    ]
    for offset in cfg.nid_offsets_px:
        variants.append((f'nid_{offset:g}px', f'near-identity baseline, l = {offset:g} px',
                         dataclasses.replace(base, strategy=Strategy.NID, nid_offset=offset * mpp), None))
    out = {}
    for k, (name, description, params, lim) in enumerate(variants):
        out[name], _ = _variant(name, description, sc, params, init, cfg.ticks, lim)
        if progress:
            progress(k + 1)
    return out


def experiment_b(cfg: ReproduceConfig, progress: Progress | None = None) -> dict[str, VariantResult]:
    """Scenario B: convergence before the switch at 300 and after it."""
    sc = cfg.scenario('paper_dynamic')
    init = sc.initial.draw(sc.num_agents, rounds=cfg.rounds_b, seed=cfg.seed_b)
    out = {}
    for k, (name, description, params) in enumerate([
        ('iocs', 'IOCS, faithful eq. 21', sc.control),
        ('iocs_clipped', 'IOCS, clipped eq. 21', dataclasses.replace(sc.control, reference=Reference.CLIPPED)),
    ]):
        result, full = _variant(name, description, sc, params, init, cfg.ticks)
        before = full.phase_ticks[:, 0]
        result.extra = {
            'before_switch_by_300': float(np.mean(before > 0)),
            'before_switch_steps_median': steps_summary(before)[0],
            'after_switch_steps_iqr': steps_summary(full.converged_tick)[1],
        }
        out[name] = result
        if progress:
            progress(k + 1)
    return out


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
    """CMAE variants and convergence steps per (round, lambda), method.md 5; the first lambda is the reference."""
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


def experiment_c(cfg: ReproduceConfig, progress: Progress | None = None) -> list[dict[str, Any]]:
    """The lambda sweep, N x lambda x rounds, with one worker process per task."""
    tasks = [(str(cfg.config_dir), n, ref, cfg.lambdas_px, cfg.rounds_c, cfg.ticks, cfg.seed_c)
             for ref in cfg.c_references for n in sorted(cfg.ns_c, reverse=True)]
    results = []
    if cfg.workers > 1:
        import multiprocessing as mp
        with mp.get_context('fork').Pool(cfg.workers) as pool:
            for k, item in enumerate(pool.imap_unordered(sweep_task, tasks)):
                results.append(item)
                if progress:
                    progress(k + 1)
    else:
        for k, task in enumerate(tasks):
            results.append(sweep_task(task))
            if progress:
                progress(k + 1)
    return sorted(results, key=lambda r: (r['reference'], r['n']))


def example_run(cfg: ReproduceConfig, name: str, overrides: tuple[str, ...], ticks: int,
                seed: int) -> tuple[Scenario, BatchResult]:
    """One recorded round for the trajectory figures."""
    sc = cfg.scenario(name, overrides)
    init = sc.initial.draw(sc.num_agents, rounds=1, seed=seed)
    return sc, simulate(sc.control, sc.formation, init, ticks, sc.run.convergence_box, record=True)
