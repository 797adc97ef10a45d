#!/usr/bin/env python3
"""Free-running formations over a bad network: three "hosts" in network namespaces (needs root).

The run (referee, simulator, agent 0) on host ``main``, agents 1 and 2 on ``h1``, agent 3 on ``h2``
(``iocs host --once``), every process on the lab's ``lan0`` only (tests/netns_lab.py). Faults on
every link between two hosts: loss (iptables ``statistic`` in INPUT), delay (NFQUEUE delayer in
OUTPUT), or a partition of ``h1`` for 5 s from tick 40. Policies of the remote agents:

- ``after``: the agent defaults (neighbour data paired by stamp, own-loop delay predicted);
- ``before``: ``neighbour_pairing=latest predict_own=false`` (what the agents did before).

Prints, per condition and policy, how many runs converged and at which tick (counted from tick 0,
free-running: 50 ticks a second), and the largest excursion outside the arena. ``--model`` prints
the same conditions in the network model of tests/netsim.py (no ROS, idealised, deterministic).
Figures from a shared, loaded 2-core machine: compare policies within one invocation.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests'))

from netns_lab import Lab, MultiHostRun, unavailable  # noqa: E402

from iocs_bringup.processes import reserve_domain  # noqa: E402

PLACEMENT = {'main': (0,), 'h1': (1, 2), 'h2': (3,)}
CONDITIONS = {
    'clean': {},
    'loss5': {'loss': 0.05},
    'loss20': {'loss': 0.2},
    'loss30': {'loss': 0.3},
    'delay20j5': {'delay': 0.02, 'jitter': 0.005},
    'delay50': {'delay': 0.05},
    'loss10+delay20': {'loss': 0.1, 'delay': 0.02},
    'loss20+delay50': {'loss': 0.2, 'delay': 0.05},
    'partition5s': {'partition': 5.0},
}
POLICIES = {
    'after': (),
    'before': ('--agent-param', 'neighbour_pairing=latest', '--agent-param', 'predict_own=false'),
}


def one_run(condition: dict, policy: tuple[str, ...], out: Path) -> dict:
    with reserve_domain() as claim, Lab(list(PLACEMENT)) as lab:
        faults = {k: v for k, v in condition.items() if k != 'partition'}
        if faults:
            lab.impair(**faults, seed=time.monotonic_ns() % 1000)
        mh = MultiHostRun(lab, 'circle_4', PLACEMENT, claim.domain_id, out, host_extra=policy)
        try:
            mh.start()
            if 'partition' in condition:
                mh.wait_for_tick(40)
                lab.partition('h1')
                time.sleep(condition['partition'])
                lab.heal('h1')
            return mh.finish()
        finally:
            mh.close()


def model(conditions: list[str], runs: int) -> None:
    from netsim import Network, free_running

    from iocs_agent.runtime import NeighbourPolicy
    from iocs_agent.scenario import load_scenario

    sc = load_scenario(REPO / 'config/scenarios/circle_4.yaml', ['run.mode=free'])
    hosts = [0, 1, 1, 2]
    policies = {'after': NeighbourPolicy(), 'before': NeighbourPolicy('latest', predict_own=False)}
    print('\nnetwork model (tests/netsim.py), circle_4 seed 1, agents on hosts', hosts)
    print(f'{"condition":16s} {"policy":7s} converged  ticks (each run)')
    for name in conditions:
        cond = dict(CONDITIONS[name])
        cuts = [(1, 0.8, 0.8 + cond.pop('partition'))] if 'partition' in cond else []
        for pname, policy in policies.items():
            ticks = []
            for k in range(runs):
                try:
                    o = free_running(sc, hosts, Network(seed=k, cuts=cuts, **cond), policy, max_ticks=3000, seed=1)
                    ticks.append(o.converged_tick)
                except ValueError:  # a robot so far out that its own agent refuses the pose
                    ticks.append(None)
            ok = [t for t in ticks if t is not None]
            print(f'{name:16s} {pname:7s} {len(ok):3d}/{runs:<3d}   {ticks}', flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--conditions', default='clean,loss10+delay20,loss20+delay50',
                        help=f'comma-separated, of {", ".join(CONDITIONS)}')
    parser.add_argument('--policies', default='after,before')
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--model', action='store_true', help='also the network model (fast, no ROS)')
    args = parser.parse_args()
    conditions = args.conditions.split(',')
    if args.model:
        model(conditions, args.runs)
    reason = unavailable()
    if reason:
        raise SystemExit(f'no network namespaces: {reason}')
    print(f'\nnamespaces, circle_4 free-running, placement {PLACEMENT}, {args.runs} runs each')
    print(f'{"condition":16s} {"policy":7s} converged  median  ticks (each run; - = not converged)   max excursion [m]')
    with tempfile.TemporaryDirectory() as tmp:
        for name in conditions:
            for pname in args.policies.split(','):
                rows = []
                for _ in range(args.runs):
                    summary = one_run(CONDITIONS[name], POLICIES[pname], Path(tmp))
                    rows.append(summary)
                ticks = [s['converged_tick'] if s['converged'] else None for s in rows]
                ok = [t for t in ticks if t is not None]
                median = f'{statistics.median(ok):6.0f}' if ok else '     -'
                shown = ' '.join('-' if t is None else str(t) for t in ticks)
                excursion = max(s['max_excursion_m'] for s in rows)
                print(f'{name:16s} {pname:7s} {len(ok):3d}/{len(rows):<3d}  {median}  {shown:40s} {excursion:.2f}',
                      flush=True)


if __name__ == '__main__':
    main()
