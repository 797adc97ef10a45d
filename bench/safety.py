#!/usr/bin/env python3
"""Cost of the safety stage per tick, and the safety experiment's key figures.

Cost: ``safe_command`` for one agent (what an agent node calls every tick; 5 sensed robots, the
arena) and for a batch of 1000 rounds x 6 agents (what the batch simulator calls), next to the
control law's own ``step`` and ``nearby_robots`` on the same inputs; situations are taken from a
real run (every 25th tick of turn-in-place + barrier on ``epuck_circle_6``), so that the share of
robots whose command the stage must change is what it is in practice. CPU time, median of repeats.
Then the experiment of ``iocs reproduce`` (``iocs_sim.safety_experiment``) at ``--rounds`` starts.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from iocs_agent.law import initial_state, relative_measurements, step
from iocs_agent.safety import safe_command
from iocs_agent.scenario import load_scenario
from iocs_agent.sensing import nearby_robots
from iocs_sim.batch import simulate
from iocs_sim.safety_experiment import RECOMMENDED, SafetyConfig, experiment_safety, markdown
from iocs_sim.world import World

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def cpu(call, repeats: int) -> float:
    """Median CPU seconds of one call."""
    times = []
    for _ in range(repeats):
        start = time.process_time()
        call()
        times.append(time.process_time() - start)
    return float(np.median(times))


def situations(rounds: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses (K, 6, 3) and nominal commands (K, 6) of a real run, every 25th tick of the first 1000."""
    sc = load_scenario(CONFIG / 'scenarios' / 'epuck_circle_6.yaml', ['control.reference=turn_in_place'])
    init = sc.initial.draw(6, rounds=rounds, seed=3, min_separation=2 * sc.body_radius + RECOMMENDED.margin)
    world = World(sc.control.dt, limits=sc.robot, body_radius=sc.body_radius, arena=sc.arena)
    res = simulate(sc.control, sc.formation, init, 1000, sc.run.convergence_box, world=world, safety=RECOMMENDED,
                   record=True)
    poses = res.poses[:-1:25].reshape(-1, 6, 3)
    commands = res.commands[::25].reshape(-1, 6, 2)
    return poses, commands[..., 0], commands[..., 1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--rounds', type=int, default=200, help='starts per case of the experiment (reproduce: 1000)')
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--skip-experiment', action='store_true')
    args = parser.parse_args()
    sc = load_scenario(CONFIG / 'scenarios' / 'epuck_circle_6.yaml')
    limits, arena = sc.control.wheel_limits, sc.arena
    poses, v, omega = situations(25)
    print(f'situations: {poses.shape[0]} snapshots of 6 robots from a recorded run (turn in place + barrier)')

    batch = np.arange(1000) % poses.shape[0]
    big_poses, big_v, big_omega = poses[batch], v[batch], omega[batch]
    nearby, near = nearby_robots(big_poses, RECOMMENDED.sensing_radius)
    _, _, info = safe_command(RECOMMENDED, limits, big_poses, big_v, big_omega, nearby, near, True, arena)
    print(f'  the stage changes {100 * info.modified.mean():.1f} % of the commands, '
          f'{100 * (info.active > 0).mean():.1f} % have an active condition, braked {100 * info.braked.mean():.2f} %')

    print('cost per tick (CPU time, median):')
    batch_cost = cpu(lambda: safe_command(RECOMMENDED, limits, big_poses, big_v, big_omega, nearby, near, True,
                                          arena), 7)
    near_cost = cpu(lambda: nearby_robots(big_poses, RECOMMENDED.sensing_radius), 7)
    params = sc.control
    state = initial_state(params, big_poses, np.zeros((1000, 6), bool))
    index, mask = sc.formation.neighbour_table()
    z, eta = relative_measurements(big_poses, np.take(big_poses, index, axis=1))
    masks = np.broadcast_to(mask, (1000,) + mask.shape)
    goal = sc.formation.desired_at(0)
    law_cost = cpu(lambda: step(params, state, z, eta, np.take(state.position_estimate, index, axis=1),
                                np.take(state.psi, index, axis=1), masks, goal), 7)
    print(f'  batch 1000 x 6: safe_command {batch_cost * 1e3:6.1f} ms, nearby_robots {near_cost * 1e3:5.1f} ms, '
          f'law.step {law_cost * 1e3:6.1f} ms  (stage / law = {batch_cost / law_cost:.1f})')

    one = []
    for k in range(min(60, poses.shape[0])):
        nb, nr = nearby_robots(poses[k], RECOMMENDED.sensing_radius)
        for i in range(6):
            one.append((poses[k, i], v[k, i], omega[k, i], nb[i], nr[i]))
    changed = [case for case in one
               if safe_command(RECOMMENDED, limits, *case[:3], case[3], case[4], True, arena)[2].modified]

    def run_all(cases: list) -> None:
        for pose, vv, ww, nb, nr in cases:
            safe_command(RECOMMENDED, limits, pose, vv, ww, nb, nr, True, arena)

    per_call = cpu(lambda: run_all(one), 5) / len(one)
    per_changed = cpu(lambda: run_all(changed), 5) / max(1, len(changed)) if changed else float('nan')
    single = initial_state(params, poses[0, 1], False)
    z1, eta1 = relative_measurements(poses[0, 1], poses[0, [0]])
    law_one = cpu(lambda: [step(params, single, z1, eta1, np.zeros((1, 2)), np.zeros(1), np.ones(1, bool), goal[1])
                           for _ in range(200)], 5) / 200
    print(f'  one agent: safe_command {per_call * 1e6:6.0f} us per tick on average, {per_changed * 1e6:6.0f} us '
          f'when it changes the command ({len(changed)} of {len(one)} cases); law.step {law_one * 1e6:5.0f} us')

    if args.skip_experiment:
        return
    cfg = SafetyConfig(CONFIG, rounds=args.rounds, workers=args.workers)
    start = time.monotonic()
    data = experiment_safety(cfg)
    wall = time.monotonic() - start
    print(f'experiment: {args.rounds} starts per case, {wall:.0f} s wall with {args.workers} workers, CPU per row:')
    for case in data['cases'].values():
        for row in case['rows']:
            print(f'  {case["title"][:8]:8s} {row["variant"]:30s} {row["cpu_seconds"]:6.0f} s')
    print('\n'.join(markdown(data)))


if __name__ == '__main__':
    main()
