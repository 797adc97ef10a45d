"""Lock-step equivalence: the distributed system (agent processes + sim over DDS) and the batch
simulator, from the same initial poses, give the same trajectories to <= 1e-9 m at every tick."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS
from rosbags.highlevel import AnyReader

from iocs_agent.scenario import load_scenario
from iocs_bringup.orchestrator import run
from iocs_sim.batch import simulate
from iocs_sim.world import World

TICKS = 400


def bag_positions(bag: Path, n: int, dt: float) -> dict[tuple[int, int], np.ndarray]:
    out = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith('/pose')]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            agent = int(conn.topic.split('/')[1].removeprefix('agent_'))
            tick = round((msg.header.stamp.sec * 1e9 + msg.header.stamp.nanosec) / (dt * 1e9))
            out[(tick, agent)] = np.array([msg.pose.position.x, msg.pose.position.y])
    return out


@pytest.mark.parametrize('pack', [1, 4])
def test_distributed_lockstep_equals_batch(scenario_path, tmp_path, domain_id, pack):
    # The seed as ``--seed`` gives it: the run's scenario.yaml must record it for the batch below. Packed,
    # the agents' own poses of a tick are observed in one call and their steps taken in another.
    result = run(scenario_path, [f'run.max_ticks={TICKS}'], output_dir=tmp_path, seed=11, pack=pack,
                 domain_id=domain_id, stop_on_convergence=False, progress=lambda _line: None)
    assert result.reason == 'max_ticks', result.reason
    sc = load_scenario(Path(result.run_dir) / 'scenario.yaml')
    recorded = bag_positions(Path(result.bag_path), sc.num_agents, sc.control.dt)
    assert sc.initial.seed == 11
    batch = simulate(sc.control, sc.formation, sc.initial.draw(sc.num_agents), TICKS, sc.run.convergence_box,
                     world=World.of_scenario(sc), record=True)
    ticks = sorted({k for k, _ in recorded})
    assert ticks[0] == 0 and ticks[-1] == TICKS and len(ticks) == TICKS + 1
    worst = 0.0
    for k in ticks:
        for i in range(sc.num_agents):
            worst = max(worst, float(np.hypot(*(recorded[(k, i)] - batch.poses[k, 0, i, :2]))))
    assert worst <= 1e-9, f'largest difference {worst:.3g} m'
    # The run did something: the robots moved and converged.
    assert result.converged


def test_distributed_lockstep_equals_batch_with_the_safety_stage(tmp_path, domain_id):
    # E-puck bodies, wheel limits and the barrier stage; the sim node publishes each agent's nearby
    # robots, the agents filter their commands with them. Seed 3: without the stage two bodies touch in
    # these ticks, so the stage has work to do.
    overrides = [f'run.max_ticks={TICKS}', 'initial.seed=3', 'run.mode=lockstep', 'control.safety=barrier']
    result = run(SCENARIOS / 'epuck_static.yaml', overrides, output_dir=tmp_path, domain_id=domain_id,
                 stop_on_convergence=False, progress=lambda _line: None)
    assert result.reason == 'max_ticks', result.reason
    sc = load_scenario(Path(result.run_dir) / 'scenario.yaml')
    assert sc.safety.kind == 'barrier'
    recorded = bag_positions(Path(result.bag_path), sc.num_agents, sc.control.dt)
    world = World.of_scenario(sc)
    start = sc.initial.draw(sc.num_agents, min_separation=2.0 * world.body_radius)  # as the sim node draws
    safe = simulate(sc.control, sc.formation, start, TICKS, sc.run.convergence_box, world=world, record=True,
                    stop_when_converged=False, safety=sc.safety)
    unsafe = simulate(sc.control, sc.formation, start, TICKS, sc.run.convergence_box, world=world, record=True,
                      stop_when_converged=False)
    assert len({k for k, _ in recorded}) == TICKS + 1
    worst = max(float(np.hypot(*(recorded[(k, i)] - safe.poses[k, 0, i, :2])))
                for k in range(TICKS + 1) for i in range(sc.num_agents))
    assert worst <= 1e-9, f'largest difference {worst:.3g} m'
    # The stage acted: it kept the bodies apart where the law alone let them touch.
    assert np.abs(safe.poses[..., :2] - unsafe.poses[..., :2]).max() > 0.01
    assert safe.min_gap[0] >= sc.safety.margin and unsafe.min_gap[0] < 1e-6
    assert safe.body_excursion[0] == 0.0
    # Seed 3 holds a robot still until it escapes (safety.escape_after) within these ticks: the memory,
    # not only the filter, agrees.
    no_escape = simulate(sc.control, sc.formation, start, TICKS, sc.run.convergence_box, world=world, record=True,
                         stop_when_converged=False, safety=dataclasses.replace(sc.safety, escape_after=0.0))
    assert safe.escapes[0] >= 1 and np.abs(safe.poses[..., :2] - no_escape.poses[..., :2]).max() > 0.01
