#!/usr/bin/env python3
"""Scale-out on one machine: many agents, packed processes, the executor, the discovery server.

Scenarios of N agents are generated here (:func:`write_scenario`): a circle of N in a px arena large
enough for it, with the binary-tree-like graph of method.md 9 (agent 1 observes 0, agent i >= 2
observes (i-1)//2 and i-1; the paper's two-predecessor chain does not converge at N = 64) and the
clipped eq. 21 (with the faithful one robots loop kilometres away at N = 64, method.md F15, and an
agent drops its own implausible pose: a lock-step run then stops at that tick).

Sections (``--sections``, default all):

``lockstep``   N = 4 (scenario A) unpacked and packed, N = 16/32/64 packed: ticks/s and the
               ratio to real time, CPU per tick over all processes (start-up excluded).
``free``       free-running at 50 Hz, N = 16/32/64: CPU per agent, the fraction of ticks in which
               every agent received its own pose and inputs and commanded (a cmd_vel matched to
               that tick's pose, and its state of that tick), the same counting a command only
               if it reached the recorder before the simulator's next step ("before the next
               tick"), pose -> command latency p50/p99 (both arrivals at the recorder), tick ->
               command (from the simulator's step), convergence, the fraction of stop commands
               before convergence (a stop on late inputs, or a robot parked early), and the
               simulator's own account (its log's last line, :meth:`iocs_sim.node.SimNode.
               commanded_line`): the steps before which every agent's command was new (arrived
               after the step before).
``executors``  the same workloads on every executor of ``iocs_agent.spin`` (``IOCS_EXECUTOR``):
               lock-step N = 4 packed, free-running N = 16 packed.

Figures depend on the machine's load: run it with ``nice -n 10`` on a shared machine; the load
average is printed with every run. Ratios measured in one invocation mean more than absolute numbers.

    .venv/bin/python bench/scale.py [--sections lockstep free executors] [--n 16 32 64] [--pack K]
        [--seconds 30] [--ticks 400] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from iocs_agent.spin import EXECUTOR_ENV, EXECUTORS
from iocs_bringup.bagread import extract_run, read_bag
from iocs_bringup.orchestrator import RunResult, run
from iocs_sim.node import parse_commanded

REPO = Path(__file__).resolve().parents[1]
DT = 0.02
SPACING_PX = 40.0  # between neighbours on the circle
MARGIN_PX = 80.0


def binary_tree_edges(n: int) -> list[list[int]]:
    """``[observer, observed]``: 1 -> 0; i >= 2 -> (i-1)//2 and i-1 (depth grows like log2 N)."""
    edges = [[1, 0]] if n > 1 else []
    for i in range(2, n):
        edges += [[i, (i - 1) // 2], [i, i - 1]]
    return edges


def scenario_dict(n: int, mode: str = 'lockstep', seed: int = 1, max_ticks: int = 3000) -> dict[str, Any]:
    """A circle of ``n`` agents (px), random start in the arena, the binary-tree-like graph."""
    radius = max(n * SPACING_PX / (2 * math.pi), 60.0)
    side = round(2 * (radius + MARGIN_PX), 3)
    centre = side / 2
    desired = [[round(centre + radius * math.sin(2 * math.pi * k / n), 3),
                round(centre + radius * math.cos(2 * math.pi * k / n), 3)] for k in range(n)]
    return {
        'name': f'scale_{n}', 'description': f'{n} agents on a circle, binary-tree-like graph (bench/scale.py)',
        'agents': n, 'phases': [{'start_tick': 0, 'desired': desired}], 'units': 'px', 'metres_per_pixel': 0.0025,
        'arena': {'width': side, 'height': side, 'enforce_bounds': False}, 'graph': {'edges': binary_tree_edges(n)},
        'desired_heading': 0.0, 'gains': str(REPO / 'config/gains/table1.yaml'),
        'robot': str(REPO / 'config/robots/epuck.yaml'),
        'control': {'dt': DT, 'update_step': 1.0, 'iocs': True, 'strategy': 'ncs', 'reference': 'clipped',
                    'dead_zone': 1.0e-6, 'nid_offset': 10.0, 'estimate_init': 'own_position',
                    'saturate_commands': False},
        'initial': {'seed': seed, 'x_range': [MARGIN_PX, side - MARGIN_PX], 'y_range': [MARGIN_PX, side - MARGIN_PX],
                    'leader_heading': 0.0},
        'run': {'mode': mode, 'max_ticks': max_ticks, 'convergence_box': 6.0, 'wall_timeout': 900.0,
                'command_timeout': 0.25, 'sim_saturation': False},
    }


def write_scenario(directory: Path, n: int, **kw: Any) -> Path:
    """Write :func:`scenario_dict` to ``directory/scale_<n>.yaml``."""
    path = Path(directory) / f'scale_{n}.yaml'
    path.write_text(yaml.safe_dump(scenario_dict(n, **kw), sort_keys=False))
    return path


def run_cpu(result: RunResult) -> dict[str, float]:
    """CPU seconds of each child while ticking (start-up excluded)."""
    return {k: v - result.startup_cpu_seconds.get(k, 0.0) for k, v in result.cpu_seconds.items()}


def load() -> str:
    return '/'.join(f'{x:.1f}' for x in os.getloadavg())


def _run(scenario: Path, overrides: list[str], out: str, executor: str | None, **kw: Any) -> RunResult:
    old = os.environ.get(EXECUTOR_ENV)
    if executor:
        os.environ[EXECUTOR_ENV] = executor
    try:
        return run(scenario, overrides, output_dir=out, stop_on_convergence=False, progress=lambda _line: None,
                   startup_timeout=240.0, **kw)
    finally:
        if old is None:
            os.environ.pop(EXECUTOR_ENV, None)
        else:
            os.environ[EXECUTOR_ENV] = old


def lockstep(scenario: Path, n: int, pack: int, ticks: int, executor: str | None = None) -> dict[str, Any]:
    """One lock-step run of ``ticks`` ticks; ticks/s, CPU per tick."""
    load_before = load()
    with tempfile.TemporaryDirectory() as out:
        r = _run(scenario, [f'run.max_ticks={ticks}'], out, executor, pack=pack)
    cpu = run_cpu(r)
    row = {'section': 'lockstep', 'n': n, 'pack': pack, 'executor': executor or 'default', 'reason': r.reason,
           'ticks': r.ticks, 'ticks_per_s': r.ticks / r.run_time if r.run_time else 0.0,
           'cpu_ms_per_tick': 1e3 * sum(cpu.values()) / max(r.ticks, 1),
           'agent_cpu_ms_per_tick': 1e3 * sum(v for k, v in cpu.items() if k.startswith('agent')) / max(r.ticks, 1),
           'startup_s': r.wall_time - r.run_time, 'converged_tick': r.converged_tick, 'load': load_before,
           'cpu_by_process_ms_per_tick': {k: round(1e3 * v / max(r.ticks, 1), 2) for k, v in cpu.items()}}
    row['real_time'] = row['ticks_per_s'] * DT
    return row


def free_running(scenario: Path, n: int, pack: int, seconds: float, executor: str | None = None) -> dict[str, Any]:
    """One free-running run of ``seconds`` s at 50 Hz, recorded; the figures are computed from the bag."""
    load_before = load()
    ticks = int(round(seconds / DT))
    with tempfile.TemporaryDirectory() as out:
        r = _run(scenario, ['run.mode=free', f'run.max_ticks={ticks}'], out, executor, pack=pack)
        data = extract_run(read_bag(r.bag_path)) if r.bag_path and Path(r.bag_path).exists() else None
        sim_log = Path(r.run_dir) / 'logs' / 'sim.log'
        commanded = parse_commanded(sim_log.read_text(errors='replace')) if sim_log.exists() else None
    cpu = run_cpu(r)
    agent_cpu = sum(v for k, v in cpu.items() if k.startswith('agent'))
    row: dict[str, Any] = {
        'section': 'free', 'n': n, 'pack': pack, 'executor': executor or 'default', 'reason': r.reason,
        'run_time_s': r.run_time, 'core_per_agent': agent_cpu / r.run_time / n if r.run_time else float('nan'),
        'cores_total': sum(cpu.values()) / r.run_time if r.run_time else float('nan'),
        'startup_s': r.wall_time - r.run_time, 'converged_tick': r.converged_tick, 'load': load_before,
        'core_by_process': {k: round(v / r.run_time, 3) for k, v in cpu.items()} if r.run_time else {}}
    if data is not None:
        row.update(tick_figures(data, r.converged_tick))
    if commanded is not None:  # the simulator's own account: a new command of every robot before its step
        every, steps, robot_fraction = commanded
        row.update(sim_steps=steps, sim_every_agent_fraction=every / steps if steps else float('nan'),
                   sim_agent_step_fraction=robot_fraction)
    return row


def tick_figures(data: Any, converged_tick: int | None = None) -> dict[str, Any]:
    """From a free-running bag: ticks the simulator published, the fraction in which every agent
    commanded (a cmd_vel matched to that tick's own pose, and its state of that tick recorded), and
    pose -> command latency at the recorder.

    Two readings of "commanded in the tick". ``every_agent_fraction``: the command reached the
    recorder before the agent's next pose did (the matching of :mod:`iocs_bringup.bagread`). The
    simulator publishes a tick's poses one after another, so for the agents it publishes last this
    lets a command through up to the length of that burst after the simulator's next step, which
    moved the robot by the command before (and the command after overwrites it). ``every_agent_in_
    time_fraction``: the command reached the recorder before the next tick's stamp (the simulator's
    clock when it stepped; the recorder's receive times are on the same system clock: the times DDS
    received the messages in the recorder's process, not when the recorder took them). It is a
    stricter proxy, not the simulator's own account: the recorder can receive a command before the
    busy simulator does, and two late steps stamped into one tick leave only the later stamp.
    ``stamp_to_command_*``: from the simulator's step to the command at the recorder (the budget is
    one tick, 20 ms).

    A zero command counts as a command: a parked robot's is zero (counting only non-zero ones, as
    this bench once did, made every tick after convergence a miss). The zero commands before
    ``converged_tick`` (a tick of the run: the bench's scenarios have one phase, so the summary's
    tick after the last phase's start is the run's) are reported apart (``stop_fraction_before_convergence``)."""
    recorded = np.flatnonzero((data.pose_receive_ns >= 0).any(axis=1))
    published = recorded[1:-1]  # the first tick starts the run, the last is cut by the end
    stamps = np.where(data.pose_stamp_ns >= 0, data.pose_stamp_ns, np.iinfo(np.int64).max).min(axis=1)
    tick_stamp, next_stamp = stamps[published], stamps[recorded[2:]]  # each tick's step, and the next one's
    cmd = data.commands[published]
    commanded = np.isfinite(cmd).all(axis=-1)
    observed = np.isfinite(data.psi[published])
    moving = published < (converged_tick if converged_tick is not None else np.inf)
    stops = commanded[moving] & (np.abs(cmd[moving]).sum(axis=-1) == 0)
    every = (commanded & observed).all(axis=1)
    recv, cmd_recv = data.pose_receive_ns[published], data.command_receive_ns[published]
    in_time = commanded & observed & (cmd_recv >= 0) & (cmd_recv < next_stamp[:, None])
    ok = (recv >= 0) & (cmd_recv >= 0)
    latency = (cmd_recv[ok] - recv[ok]) / 1e6
    from_stamp = (cmd_recv - tick_stamp[:, None])[cmd_recv >= 0] / 1e6
    span = (data.pose_receive_ns[published[-1]].max() - data.pose_receive_ns[published[0]].max()) / 1e9 \
        if len(published) > 1 else float('nan')
    return {
        'ticks_published': int(len(published)),
        'sim_rate_hz': (published[-1] - published[0]) / span if len(published) > 1 and span > 0 else float('nan'),
        'ticks_skipped_by_sim': int(published[-1] - published[0] + 1 - len(published)) if len(published) else 0,
        'every_agent_fraction': float(every.mean()) if len(every) else float('nan'),
        'agent_tick_fraction': float((commanded & observed).mean()) if len(every) else float('nan'),
        'every_agent_in_time_fraction': float(in_time.all(axis=1).mean()) if len(every) else float('nan'),
        'agent_tick_in_time_fraction': float(in_time.mean()) if len(every) else float('nan'),
        'stop_fraction_before_convergence': float(stops.sum() / max(commanded[moving].sum(), 1)),
        'poses_recorded_fraction': float((recv >= 0).mean()) if len(every) else float('nan'),
        'latency_p50_ms': float(np.percentile(latency, 50)) if len(latency) else float('nan'),
        'latency_p99_ms': float(np.percentile(latency, 99)) if len(latency) else float('nan'),
        'stamp_to_command_p50_ms': float(np.percentile(from_stamp, 50)) if len(from_stamp) else float('nan'),
        'stamp_to_command_p99_ms': float(np.percentile(from_stamp, 99)) if len(from_stamp) else float('nan'),
    }


def _fmt(row: dict[str, Any]) -> str:
    r = {k: (float('nan') if v is None and k != 'converged_tick' else v) for k, v in row.items()}
    head = f"N={r['n']:<3d} pack {r['pack']:<3d} {r['executor']:8s}"
    tail = f"start-up {r['startup_s']:.1f} s, {r['reason']}, load {r['load']}"
    if r['section'] == 'lockstep':
        return (f"lock-step {head} {r['ticks_per_s']:7.1f} ticks/s = {r['real_time']:5.2f}x real time, "
                f"CPU {r['cpu_ms_per_tick']:6.2f} ms/tick (agents {r['agent_cpu_ms_per_tick']:.2f}), "
                f"converged at {r['converged_tick']}, {tail}")
    nan = float('nan')
    return (f"free      {head} {r['core_per_agent']:.3f} core/agent ({r['cores_total']:.2f} cores in all), "
            f"every agent in {100 * r.get('every_agent_fraction', nan):5.1f} % of {r.get('ticks_published', 0)} ticks "
            f"(agent-ticks {100 * r.get('agent_tick_fraction', nan):.1f} %, sim {r.get('sim_rate_hz', nan):.1f} Hz, "
            f"stops before convergence {100 * r.get('stop_fraction_before_convergence', nan):.1f} %), "
            f"latency p50 {r.get('latency_p50_ms', nan):.1f} p99 {r.get('latency_p99_ms', nan):.1f} ms; "
            f"before the next tick: every agent in {100 * r.get('every_agent_in_time_fraction', nan):.1f} % "
            f"(agent-ticks {100 * r.get('agent_tick_in_time_fraction', nan):.1f} %), tick -> command "
            f"p50 {r.get('stamp_to_command_p50_ms', nan):.1f} p99 {r.get('stamp_to_command_p99_ms', nan):.1f} ms; "
            f"the simulator's own account: every agent's command new before "
            f"{100 * r.get('sim_every_agent_fraction', nan):.1f} % of {r.get('sim_steps', 0)} steps "
            f"(agent-steps {100 * r.get('sim_agent_step_fraction', nan):.1f} %); "
            f"converged at {r['converged_tick']}, {tail}")


def default_pack(n: int) -> int:
    """Agents per process: a process per core's worth of agents, each a whole executor (README, "Measured here")."""
    return n if n <= 16 else max(16, n // 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--sections', nargs='+', default=['lockstep', 'free', 'executors'],
                        choices=('lockstep', 'free', 'executors'))
    parser.add_argument('--n', nargs='+', type=int, default=[16, 32, 64])
    parser.add_argument('--pack', type=int, help='agents per process (default: see default_pack)')
    parser.add_argument('--seconds', type=float, default=30.0, help='free-running run length')
    parser.add_argument('--ticks', type=int, default=400, help='lock-step run length')
    parser.add_argument('--executors', nargs='+', default=list(EXECUTORS), choices=EXECUTORS)
    parser.add_argument('--json', help='also write every row to this file')
    args = parser.parse_args()
    rows: list[dict[str, Any]] = []

    def show(row: dict[str, Any]) -> None:
        rows.append(row)
        print(_fmt(row), flush=True)

    print(f'bench/scale.py on {os.cpu_count()} cores, load {load()}, {EXECUTOR_ENV}='
          f'{os.environ.get(EXECUTOR_ENV, "(default)")}', flush=True)
    paper = REPO / 'config/scenarios/paper_static.yaml'
    with tempfile.TemporaryDirectory() as scenarios:
        if 'lockstep' in args.sections:
            show(lockstep(paper, 4, 1, args.ticks))
            show(lockstep(paper, 4, 4, args.ticks))
            for n in args.n:
                show(lockstep(write_scenario(Path(scenarios), n), n, args.pack or default_pack(n), args.ticks))
        if 'free' in args.sections:
            for n in args.n:
                show(free_running(write_scenario(Path(scenarios), n), n, args.pack or default_pack(n), args.seconds))
        if 'executors' in args.sections:
            sc16 = write_scenario(Path(scenarios), 16)
            for executor in args.executors:
                show(lockstep(paper, 4, 4, args.ticks, executor))
                show(free_running(sc16, 16, 16, args.seconds / 2, executor))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str))
    print(f'done, load {load()}', file=sys.stderr)


if __name__ == '__main__':
    main()
