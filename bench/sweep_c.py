#!/usr/bin/env python3
"""The full lambda sweep of experiment C: 8 lambdas x N = 3..6 x 1000 rounds = 32,000 runs.

Prints wall time, runs/s and peak memory (this process and its workers). Target on 2 cores:
<= 60 s and <= 2 GB.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

from iocs_sim.experiments import ReproduceConfig, experiment_c

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--rounds', type=int, default=1000)
    parser.add_argument('--workers', type=int, default=2)
    args = parser.parse_args()
    cfg = ReproduceConfig(REPO / 'config', rounds_c=args.rounds, workers=args.workers, c_references=('faithful',))
    start = time.monotonic()
    results = experiment_c(cfg)
    wall = time.monotonic() - start
    runs = len(cfg.lambdas_px) * len(cfg.ns_c) * cfg.rounds_c
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f'lambda sweep: {runs} runs ({len(cfg.lambdas_px)} lambdas x N {cfg.ns_c} x {cfg.rounds_c} rounds), '
          f'{args.workers} worker processes')
    print(f'  wall time      {wall:.1f} s')
    print(f'  runs/s         {runs / wall:.0f}')
    print(f'  peak memory    {own:.0f} MB (main), {workers:.0f} MB (largest worker)')
    for r in results:
        print(f'  N={r["n"]}: converged ' + ' '.join(f'{c:.3f}' for c in r['converged']))


if __name__ == '__main__':
    main()
