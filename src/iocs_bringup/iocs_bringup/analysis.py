"""Metrics of recorded runs (``iocs analyze``, ``iocs compare``), from :class:`RunData` arrays.

Convergence is decided by the same :class:`ConvergenceTracker` as the orchestrator's, so that the
analysis of a bag reports the tick that the run's summary printed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from iocs_agent.formation import position_errors
from iocs_agent.geometry import rotate, wrap_angle
from iocs_agent.law import ControlParams, controlled_point
from iocs_agent.names import CLOCK_TOPIC
from iocs_agent.scenario import Scenario
from iocs_agent.units import m_to_px
from iocs_bringup.bagread import RunData
from iocs_bringup.tracker import ConvergenceTracker
from iocs_sim.statistics import summary as value_summary

FloatArray = NDArray[np.float64]

DEFAULT_BOX = 0.015  # m: 6 px at 0.0025 m/px, when the bag carries no scenario


@dataclass
class Analysis:
    """The metrics of one run; ``summary`` is what summary.json holds."""

    run: RunData
    summary: dict[str, Any]
    position_error: FloatArray  # (T, N) m, controlled point to desired
    heading_error: FloatArray  # (T, N) rad
    intermediate_world: FloatArray  # (T, N, 2) virtual points in the world frame
    intermediate_heading: FloatArray  # (T, N) theta - psi, unwrapped
    true_position_error: FloatArray | None = None  # (T, N) m from the simulator's true poses (camera runs)
    true_heading_error: FloatArray | None = None  # (T, N) rad from the simulator's true poses (camera runs)


def tick_phrase(tick: int, phase_start: int) -> str:
    """Say which tick a tick counted from a phase's start is: ``tick 140 of the run`` (first phase),
    else ``tick 167 after the formation switch at tick 300 (tick 467 of the run)``."""
    if phase_start == 0:
        return f'tick {tick} of the run'
    return f'tick {tick} after the formation switch at tick {phase_start} (tick {tick + phase_start} of the run)'


def topic_statistics(run: RunData) -> dict[str, dict[str, float]]:
    """Per topic: message count, mean rate and the longest gap between arrivals [s]."""
    times: dict[str, list[int]] = {}
    for topic, t, _ in run.contents.messages:
        times.setdefault(topic, []).append(t)
    out = {}
    for topic, ts in sorted(times.items()):
        arr = np.array(ts, dtype=np.int64)
        span = (arr[-1] - arr[0]) / 1e9 if len(arr) > 1 else 0.0
        gaps = np.diff(arr) / 1e9 if len(arr) > 1 else np.zeros(0)
        out[topic] = {'count': len(arr), 'rate_hz': (len(arr) - 1) / span if span > 0 else 0.0,
                      'max_gap_s': float(gaps.max()) if len(gaps) else 0.0}
    return out


def vision_accuracy(run: RunData) -> dict[str, Any] | None:
    """How the vision node saw the simulator's robots (runs through the rendered camera), per agent:
    the fraction of true poses it measured and its position [m] / heading [rad] errors; None when no
    true poses were recorded."""
    if run.truth is None:
        return None
    ticks = min(len(run.truth), run.num_ticks)
    truth, seen = run.truth[:ticks], run.poses[:ticks]
    out: dict[str, Any] = {}
    for i in range(run.num_agents):
        shown = np.isfinite(truth[:, i, 0])
        both = shown & np.isfinite(seen[:, i, 0])
        position = np.hypot(*(seen[both, i, :2] - truth[both, i, :2]).T)
        heading = np.abs(wrap_angle(seen[both, i, 2] - truth[both, i, 2]))
        out[str(i)] = {'found_fraction': float(both.sum() / max(shown.sum(), 1)),
                       'position_error_m': value_summary(position), 'heading_error_rad': value_summary(heading)}
    return out


def analyze(run: RunData, box: float | None = None) -> Analysis:
    """Compute every metric of a recorded run."""
    sc = run.scenario
    control = sc.control if sc else ControlParams(dt=run.dt)
    box = box if box is not None else (sc.run.convergence_box if sc else DEFAULT_BOX)
    mpp = sc.metres_per_pixel if sc else 1.0
    n, ticks = run.num_agents, run.num_ticks
    tracker = ConvergenceTracker(run.formation, control, box, max_ticks=10**9, arena=sc.arena if sc else None)
    complete = np.all(np.isfinite(run.poses[..., 0]), axis=1)
    for k in np.flatnonzero(complete):
        for i in range(n):
            tracker.on_pose(i, int(k), run.poses[k, i])
    desired = np.array([run.formation.desired_at(k) for k in range(ticks)])
    points = controlled_point(control, run.poses)
    pos_err = position_errors(points, desired)
    head_err = wrap_angle(run.poses[..., 2] - run.formation.desired_heading)
    true_err = true_head_err = None
    if run.truth is not None:
        true_err = position_errors(controlled_point(control, run.truth), desired)
        true_head_err = wrap_angle(run.truth[..., 2] - run.formation.desired_heading)
    inter_world = run.poses[..., :2] + rotate(run.poses[..., 2], run.intermediate)
    inter_heading = run.poses[..., 2] - run.psi
    for i in range(n):  # psi is wrapped: unwrap the intermediate heading over the recorded ticks
        ok = np.isfinite(inter_heading[:, i])
        inter_heading[ok, i] = np.unwrap(inter_heading[ok, i])
    last_start = run.formation.phases[-1].start_tick
    conv_abs = tracker.converged_tick + last_start if tracker.converged_tick is not None else None
    end = conv_abs if conv_abs else ticks
    omega = run.commands[..., 1]
    turning = np.nansum(np.abs(omega[:end]), axis=0) * run.dt
    mean_rate = turning / (end * run.dt) if end else np.full(n, np.nan)

    latency: dict[str, Any] = {}
    pose_to_cmd = (run.command_receive_ns - run.pose_receive_ns) / 1e6
    valid = (run.command_receive_ns >= 0) & (run.pose_receive_ns >= 0)
    latency['pose_to_command_ms'] = value_summary(pose_to_cmd[valid])
    lockstep = CLOCK_TOPIC in run.contents.topics
    if not lockstep:  # stamps are wall time: camera (or sim) to recorder
        ok = (run.pose_receive_ns >= 0) & (run.pose_stamp_ns >= 0)
        latency['pose_stamp_to_recorder_ms'] = value_summary((run.pose_receive_ns - run.pose_stamp_ns)[ok] / 1e6)
    last = int(np.flatnonzero(complete)[-1]) if complete.any() else -1

    def snapshot(k: int) -> dict[str, Any]:
        return {'tick': k, 'position_error_m': pos_err[k].tolist(),
                'position_error_px': m_to_px(pos_err[k], mpp).tolist() if sc else None,
                'heading_error_rad': head_err[k].tolist()}

    summary = {
        'bag': str(run.contents.path),
        'complete': run.contents.complete,
        'note': '; '.join(note for note in (run.contents.note, *run.notes) if note),
        'dropped_messages': run.dropped,
        'scenario': sc.name if sc else None,
        'mode': 'lockstep' if lockstep else 'free',
        'agents': n,
        'dt': run.dt,
        'ticks_recorded': ticks,
        'complete_ticks': int(complete.sum()),
        'missing_pose_ticks': {str(i): int(np.sum(~np.isfinite(run.poses[:, i, 0]))) for i in range(n)},
        'convergence_box_m': box,
        'converged': tracker.converged_tick is not None,
        'converged_tick': tracker.converged_tick,  # counted from the start of the last phase
        'converged_time_s': tracker.converged_tick * run.dt if tracker.converged_tick is not None else None,
        'last_phase_start_tick': last_start,
        'converged_tick_of_run': conv_abs,
        'phase_ticks': {str(k): v for k, v in tracker.phase_ticks.items()},  # each from its phase's start
        'at_convergence': snapshot(conv_abs) if conv_abs is not None else None,
        'final': snapshot(last) if last >= 0 else None,
        'turning_rad': turning.tolist(),
        'mean_abs_omega_rad_s': mean_rate.tolist(),
        'max_excursion_m': tracker.max_excursion,
        'stalls': list(tracker.stalls),  # ticks at which the robots were found stalled (iocs_sim.liveness)
        'deadlocked': tracker.deadlocked,  # still stalled at the last tick, not converged
        'latency': latency,
        'topics': topic_statistics(run),
        'vision': vision_accuracy(run),
    }
    return Analysis(run, summary, pos_err, head_err, inter_world, inter_heading, true_err,
                    true_head_err)


def summary_markdown(a: Analysis) -> str:
    s = a.summary
    lines = [f'# Analysis of {s["bag"]}', '']
    if s['note']:
        lines += [f'**{s["note"]}**', '']
    start = s['last_phase_start_tick']
    converged = 'no'
    if s['converged']:
        since = ' after the switch' if start else ''
        converged = f'yes, at {tick_phrase(s["converged_tick"], start)}: {s["converged_time_s"]:.2f} s{since}'
    phases = a.run.formation.phases
    lines += [
        f'- scenario: {s["scenario"] or "(not recorded)"}, {s["agents"]} agents, {s["mode"]}, dt = {s["dt"]} s',
        f'- ticks recorded: {s["ticks_recorded"]} ({s["complete_ticks"]} with every pose)',
        f'- converged: {converged}',
    ]
    if len(phases) > 1:
        reached = [f'phase {k} ' + (tick_phrase(s['phase_ticks'][str(k)], phase.start_tick)
                                    if str(k) in s['phase_ticks'] else 'never') for k, phase in enumerate(phases)]
        lines.append('- first in the box: ' + '; '.join(reached))
    lines += [
        f'- largest excursion outside the arena: {s["max_excursion_m"]:.3f} m',
        '- stalls (no progress, no motion): ' + (', '.join(f'tick {k}' for k in s['stalls']) or 'none')
        + ('; **deadlocked** at the end' if s['deadlocked'] else ''),
        '',
        '| agent | position error [m] | heading error [rad] | turning until convergence [rad] '
        '| mean abs omega [rad/s] |',
        '|---|---|---|---|---|',
    ]
    snap = s['at_convergence'] or s['final'] or {'position_error_m': [math.nan] * s['agents'],
                                                 'heading_error_rad': [math.nan] * s['agents']}
    for i in range(s['agents']):
        lines.append(f'| {i} | {snap["position_error_m"][i]:.4f} | {snap["heading_error_rad"][i]:+.4f} | '
                     f'{s["turning_rad"][i]:.2f} | {s["mean_abs_omega_rad_s"][i]:.3f} |')
    where = 'convergence' if s['at_convergence'] else 'the last complete tick'
    lines += ['', f'Errors are at {where} (tick {snap.get("tick", "-")} of the run).', '',
              '| topic | messages | rate [Hz] | longest gap [s] |', '|---|---|---|---|']
    for topic, st in s['topics'].items():
        lines.append(f'| {topic} | {st["count"]} | {st["rate_hz"]:.1f} | {st["max_gap_s"]:.3f} |')
    if s.get('vision'):
        lines += ['', 'Vision against the simulator\'s true poses (rendered camera):', '',
                  '| agent | found | position p50 / p95 [mm] | heading p50 / p95 [rad] |', '|---|---|---|---|']
        for i, v in s['vision'].items():
            p, h = v['position_error_m'], v['heading_error_rad']
            if p['n']:
                lines.append(f'| {i} | {v["found_fraction"]:.1%} | {p["median"] * 1e3:.2f} / {p["p95"] * 1e3:.2f} | '
                             f'{h["median"]:.4f} / {h["p95"]:.4f} |')
            else:
                lines.append(f'| {i} | {v["found_fraction"]:.1%} | - | - |')
    lines += ['', '| latency | median | p95 | p99 | max | n |', '|---|---|---|---|---|---|']
    for name, st in s['latency'].items():
        if st['n']:
            lines.append(f'| {name} | {st["median"]:.2f} | {st["p95"]:.2f} | {st["p99"]:.2f} | {st["max"]:.2f} | '
                         f'{st["n"]} |')
    return '\n'.join(lines) + '\n'


def flatten(raw: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """A nested mapping as ``{'section.key': value}`` (lists stay values)."""
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


LABEL_VALUE_CHARS = 40  # a longer value (e.g. a list of desired positions) is cut in a label


def _label_value(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(value, separators=(',', ':'), default=str)  # as in --set
    return text if len(text) <= LABEL_VALUE_CHARS else text[:LABEL_VALUE_CHARS - 3] + '...'


def scenario_differences(scenarios: Sequence[Scenario | None]) -> list[dict[str, str]]:
    """For each run, the recorded scenario values (``section.key``, as in ``--set``) that are not the
    same in every run with a recorded scenario: what tells the runs apart. A key a run's scenario
    lacks is ``(unset)``; a run without a recorded scenario gets nothing."""
    flat = [flatten(sc.raw) if sc is not None else None for sc in scenarios]
    known = [f for f in flat if f is not None]
    keys = list(dict.fromkeys(k for f in known for k in f if k not in ('name', 'description')))
    differing = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True, default=str) for f in known}) > 1]
    return [{k: _label_value(f[k]) if k in f else '(unset)' for k in differing} if f is not None else {}
            for f in flat]


def compare(analyses: list[Analysis]) -> dict[str, Any]:
    """The runs side by side, and the CMAE of every run against the first (method.md 5).

    Each row's ``label`` is its scenario's name and the recorded scenario values in which the runs
    differ (e.g. ``paper_static control.update_step=2.0``)."""
    ref = analyses[0]
    differences = scenario_differences([a.run.scenario for a in analyses])
    rows = []
    for a, differs in zip(analyses, differences, strict=True):
        s = a.summary
        snap = s['at_convergence'] or s['final']
        label = ' '.join([s['scenario'] or '(no recorded scenario)', *(f'{k}={v}' for k, v in differs.items())])
        row = {'label': label, 'differs': differs, 'bag': s['bag'], 'scenario': s['scenario'],
               'converged_tick': s['converged_tick'], 'converged_tick_of_run': s['converged_tick_of_run'],
               'worst_position_error_m': max(snap['position_error_m']),
               'worst_heading_error_rad': max(abs(h) for h in snap['heading_error_rad']),
               'mean_abs_omega_rad_s': float(np.mean(s['mean_abs_omega_rad_s'])),
               'max_excursion_m': s['max_excursion_m']}
        if a.run.num_agents == ref.run.num_agents:
            row['cmae_rad_s'] = float(np.mean(np.abs(np.array(ref.summary['mean_abs_omega_rad_s'])
                                                     - np.array(s['mean_abs_omega_rad_s']))))
            k = min(a.run.num_ticks, ref.run.num_ticks)
            if s['converged_tick_of_run']:
                k = min(k, s['converged_tick_of_run'])
            diff = np.abs(ref.run.commands[:k, :, 1] - a.run.commands[:k, :, 1])
            row['cmae_time_aligned_rad_s'] = float(np.nanmean(np.nansum(diff, axis=0) * a.run.dt / (k * a.run.dt)))
        rows.append(row)
    return {'reference': ref.summary['bag'], 'runs': rows}


def compare_markdown(result: dict[str, Any]) -> str:
    lines = [f'# Comparison (CMAE against {result["reference"]})', '',
             'Each run is named by its scenario and the recorded scenario values in which the runs differ. '
             'Convergence: ticks after the start of the last phase (in brackets: tick of the run).', '',
             '| run | converged at tick | worst pos. error [m] | worst heading [rad] '
             '| mean abs omega [rad/s] | CMAE [rad/s] | CMAE time-aligned [rad/s] | excursion [m] | bag |',
             '|---|---|---|---|---|---|---|---|---|']
    for r in result['runs']:
        converged = f'{r["converged_tick"]} ({r["converged_tick_of_run"]})' if r['converged_tick'] else '-'
        lines.append(f'| {r["label"]} | {converged} | '
                     f'{r["worst_position_error_m"]:.4f} | {r["worst_heading_error_rad"]:.3f} | '
                     f'{r["mean_abs_omega_rad_s"]:.3f} | {r.get("cmae_rad_s", float("nan")):.3f} | '
                     f'{r.get("cmae_time_aligned_rad_s", float("nan")):.3f} | {r["max_excursion_m"]:.3f} | '
                     f'{r["bag"]} |')
    return '\n'.join(lines) + '\n'


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2, default=lambda x: None if isinstance(x, float) and math.isnan(x)
                               else float(x)))
