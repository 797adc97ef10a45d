#!/usr/bin/env python3
"""Free-running mode (wall clock, 50 Hz): per-agent CPU and pose -> command latency.

Latency is measured from the bag: for every pose of agent i, the time from its arrival at the
recorder to the arrival of agent i's next cmd_vel there (both stamped by the recorder on receipt,
so that the recorder's own delivery delay cancels). It includes the agent's reaction to its pose
and the hop of the command.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from iocs_bringup.orchestrator import run

REPO = Path(__file__).resolve().parents[1]


def latencies(bag: Path, n: int) -> dict[int, np.ndarray]:
    times: dict[str, list[int]] = {}
    with AnyReader([bag]) as reader:
        for conn, t, _raw in reader.messages():
            times.setdefault(conn.topic, []).append(t)
    out = {}
    for i in range(n):
        poses = np.array(times.get(f'/agent_{i}/pose', []))
        cmds = np.array(times.get(f'/agent_{i}/cmd_vel', []))
        if not len(poses) or not len(cmds):
            continue
        nxt = np.searchsorted(cmds, poses)
        ok = nxt < len(cmds)
        delay = (cmds[nxt[ok]] - poses[ok]) / 1e6
        out[i] = delay[delay < 20.0]  # a command within the tick that the pose starts
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--ticks', type=int, default=750, help='15 s at 50 Hz')
    parser.add_argument('--scenario', default=str(REPO / 'config/scenarios/paper_static.yaml'))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as out:
        result = run(args.scenario, ['run.mode=free', f'run.max_ticks={args.ticks}'], output_dir=out,
                     stop_on_convergence=False, progress=lambda _line: None)
        if result.reason != 'max_ticks':
            raise SystemExit(f'run ended with {result.reason}')
        lat = latencies(Path(result.bag_path), 4)
    print(f'free-running, {result.scenario}, N = 4, {result.ticks} ticks in {result.run_time:.1f} s '
          f'({result.ticks / result.run_time:.1f} Hz)')
    for name, cpu in result.cpu_seconds.items():
        print(f'  CPU {name:10s} {cpu / result.run_time:.3f} core')
    print('  pose -> command latency [ms]   p50    p95    p99   (n)')
    for i, d in lat.items():
        print(f'    agent_{i}                   {np.percentile(d, 50):5.2f}  {np.percentile(d, 95):5.2f}  '
              f'{np.percentile(d, 99):5.2f}  ({len(d)})')
    every = np.concatenate(list(lat.values()))
    print(f'    all                       {np.percentile(every, 50):5.2f}  {np.percentile(every, 95):5.2f}  '
          f'{np.percentile(every, 99):5.2f}  ({len(every)})')


if __name__ == '__main__':
    main()
