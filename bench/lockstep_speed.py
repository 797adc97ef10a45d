#!/usr/bin/env python3
"""Lock-step speed of the distributed system: scenario A, N = 4, sim + 4 agent processes + recorder.

Prints ticks/s, the ratio to real time (1 tick = dt = 20 ms), and each process's CPU use.
Run it with ``make bench`` or ``.venv/bin/python bench/lockstep_speed.py [--ticks 1000]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from iocs_bringup.orchestrator import run

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--ticks', type=int, default=1000)
    parser.add_argument('--scenario', default=str(REPO / 'config/scenarios/paper_static.yaml'))
    parser.add_argument('--no-record', action='store_true')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as out:
        result = run(args.scenario, [f'run.max_ticks={args.ticks}'], output_dir=out, stop_on_convergence=False,
                     record=not args.no_record, progress=lambda _line: None)
    if result.reason != 'max_ticks':
        raise SystemExit(f'run ended with {result.reason}')
    rate = result.ticks / result.run_time
    dt = 0.02
    print(f'lock-step, {result.scenario}, N = 4, recorder {"off" if args.no_record else "on"}')
    print(f'  ticks            {result.ticks} in {result.run_time:.2f} s')
    print(f'  speed            {rate:.1f} ticks/s = {rate * dt:.2f} x real time (dt = {dt} s)')
    print(f'  start-up         {result.wall_time - result.run_time:.2f} s (processes, discovery, teardown)')
    print('  CPU [core]       ' + ', '.join(f'{k} {v / result.run_time:.2f}' for k, v in result.cpu_seconds.items()))
    print(f'  CPU per tick     {1e3 * sum(result.cpu_seconds.values()) / result.ticks:.2f} ms (all processes)')


if __name__ == '__main__':
    main()
