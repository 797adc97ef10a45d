"""Scenario A in the batch simulator: the paper's with/without IOCS comparison (method.md 4, 8)."""

import dataclasses

import numpy as np
import pytest

from iocs_agent.formation import Formation, Phase
from iocs_agent.safety import SafetyParams
from iocs_agent.scenario import load_scenario
from iocs_sim.batch import simulate
from iocs_sim.liveness import LivenessParams
from iocs_sim.world import World, outside_distance


@pytest.fixture(scope='module')
def scenario_a():
    from conftest import SCENARIOS
    return load_scenario(SCENARIOS / 'paper_static.yaml')


def test_with_iocs_at_least_95_percent_converge_within_300_ticks(scenario_a):
    sc = scenario_a
    result = simulate(sc.control, sc.formation, sc.initial.draw(4, rounds=100), 300, sc.run.convergence_box)
    rate = np.mean(result.converged_tick > 0)
    assert rate >= 0.95, f'{rate:.0%} converged'
    assert np.all(result.converged_tick[result.converged_tick > 0] <= 300)


def test_without_iocs_none_converge_within_300_ticks(scenario_a):
    sc = scenario_a
    params = dataclasses.replace(sc.control, iocs=False)
    result = simulate(params, sc.formation, sc.initial.draw(4, rounds=100), 300, sc.run.convergence_box,
                      stop_when_converged=False)
    assert np.mean(result.converged_tick > 0) == 0.0


def test_converged_rounds_are_really_in_the_box(scenario_a):
    sc = scenario_a
    result = simulate(sc.control, sc.formation, sc.initial.draw(4, rounds=5, seed=9), 400, sc.run.convergence_box,
                      record=True, stop_when_converged=False)
    for r, tick in enumerate(result.converged_tick):
        assert tick > 0
        error = np.abs(result.poses[tick, r, :, :2] - sc.formation.desired_at(tick))
        assert np.all(error <= sc.run.convergence_box)
        before = np.abs(result.poses[tick - 1, r, :, :2] - sc.formation.desired_at(tick - 1))
        assert np.any(before > sc.run.convergence_box)


def test_rounds_are_independent(scenario_a):
    sc = scenario_a
    init = sc.initial.draw(4, rounds=3, seed=4)
    together = simulate(sc.control, sc.formation, init, 200, sc.run.convergence_box, stop_when_converged=False)
    alone = simulate(sc.control, sc.formation, init[1:2], 200, sc.run.convergence_box, stop_when_converged=False)
    assert np.array_equal(together.final_poses[1], alone.final_poses[0])


def test_bad_initial_poses_are_refused(scenario_a):
    sc = scenario_a
    with pytest.raises(ValueError, match='3 agents'):
        simulate(sc.control, sc.formation, np.zeros((1, 3, 3)), 10, 0.01)
    with pytest.raises(ValueError, match='finite'):
        simulate(sc.control, sc.formation, np.full((1, 4, 3), np.nan), 10, 0.01)


def test_single_leader_drives_to_its_goal(scenario_a):
    sc = scenario_a
    f = Formation(1, (), (Phase(0, np.array([[0.8, 0.6]])),))
    result = simulate(sc.control, f, np.array([[[0.2, 0.3, 0.0]]]), 2000, sc.run.convergence_box)
    assert result.converged_tick[0] > 0
    assert result.final_poses[0, 0, :2] == pytest.approx([0.8, 0.6], abs=sc.run.convergence_box)


def test_colliding_bodies_never_overlap_and_scenario_a_still_converges(scenario_a):
    sc = scenario_a
    radius = sc.body_radius
    start = sc.initial.draw(4, rounds=20, min_separation=2 * radius)
    result = simulate(sc.control, sc.formation, start, 600, sc.run.convergence_box,
                      world=World(sc.control.dt, body_radius=radius), record=True)
    positions = result.poses[..., :2]
    gaps = pair_gaps(positions)
    assert gaps.min() >= 2 * radius - 1e-3
    points = simulate(sc.control, sc.formation, start, 600, sc.run.convergence_box, record=True).poses[..., :2]
    point_gaps = pair_gaps(points)
    assert point_gaps.min() < radius  # without bodies the robots do drive through each other
    assert np.mean(result.converged_tick > 0) >= 0.95


def pair_gaps(positions):
    """Distances (..., pairs) between every pair of robots of positions (..., N, 2)."""
    first, second = np.triu_indices(positions.shape[-2], 1)
    return np.linalg.norm(positions[..., first, :] - positions[..., second, :], axis=-1)


# -- the safety stage in the batch ---------------------------------------------------------------

BARRIER = SafetyParams(kind='barrier')  # the recommended defaults


@pytest.fixture(scope='module')
def epuck():
    from conftest import SCENARIOS
    return load_scenario(SCENARIOS / 'epuck_static.yaml', ['control.reference=turn_in_place'])


def epuck_world(sc):
    return World(sc.control.dt, limits=sc.robot, body_radius=sc.body_radius, arena=sc.arena)


def test_safety_none_leaves_the_trajectories_alone(epuck):
    sc = epuck
    init = sc.initial.draw(4, rounds=3, seed=2, min_separation=0.084)
    plain = simulate(sc.control, sc.formation, init, 300, sc.run.convergence_box, world=epuck_world(sc), record=True)
    none = simulate(sc.control, sc.formation, init, 300, sc.run.convergence_box, world=epuck_world(sc), record=True,
                    safety=SafetyParams(kind='none'))
    assert np.array_equal(plain.poses, none.poses) and none.braked is None


def test_the_barrier_keeps_bodies_apart_and_inside_where_the_law_alone_does_not(epuck):
    sc = epuck
    init = sc.initial.draw(4, rounds=40, seed=5, min_separation=2 * sc.body_radius + BARRIER.margin)
    world = epuck_world(sc)
    unsafe = simulate(sc.control, sc.formation, init, 1500, sc.run.convergence_box, world=world)
    safe = simulate(sc.control, sc.formation, init, 1500, sc.run.convergence_box, world=world, safety=BARRIER,
                    liveness_params=LivenessParams())
    assert np.any(unsafe.min_gap <= 0) and np.any(unsafe.body_excursion > 0)  # the law alone collides and leaves
    assert np.all(safe.min_gap > 0.005) and np.all(safe.body_excursion == 0)
    assert np.mean(safe.converged_tick > 0) >= 0.9
    assert not safe.deadlocked[safe.converged_tick > 0].any()


def test_gap_and_excursion_fields_are_those_of_the_recorded_poses(epuck):
    sc = epuck
    init = sc.initial.draw(4, rounds=4, seed=6, min_separation=0.084)
    res = simulate(sc.control, sc.formation, init, 400, sc.run.convergence_box, world=epuck_world(sc), record=True)
    positions = res.poses[..., :2]
    assert np.allclose(res.min_gap, (pair_gaps(positions).min(axis=(0, 2)) - 2 * sc.body_radius), atol=1e-15)
    outside = outside_distance(positions, sc.arena, margin=sc.body_radius).max(axis=(0, 2))
    assert np.array_equal(res.body_excursion, outside)
    assert np.any(outside > 0)


def test_batch_with_safety_equals_each_agent_on_its_own(epuck):
    """What every agent node does, one agent at a time (leading shape ()), equals the batch."""
    from iocs_agent.law import initial_state, observe, published_psi, relative_measurements, step
    from iocs_agent.safety import safe_command
    from iocs_agent.sensing import nearby_robots
    sc = epuck
    params, world = sc.control, epuck_world(sc)
    init = sc.initial.draw(4, rounds=1, seed=8, min_separation=0.084)
    batch = simulate(params, sc.formation, init, 300, sc.run.convergence_box, world=world, safety=BARRIER,
                     record=True, stop_when_converged=False)
    poses = init[0]
    states = [initial_state(params, poses[i], i == 0) for i in range(4)]
    goal = sc.formation.desired_at(0)
    modified = 0
    for tick in range(300):
        if tick:
            states = [observe(params, states[i], poses[i]) for i in range(4)]
        nearby, near = nearby_robots(poses, BARRIER.sensing_radius)  # what the pose source publishes
        commands = []
        for i in range(4):
            nbrs = sc.formation.neighbours(i)
            z, eta = relative_measurements(poses[i], poses[nbrs].reshape(-1, 3))
            estimates = np.array([states[j].position_estimate for j in nbrs]).reshape(-1, 2)
            psi = np.array([published_psi(params, states[j]) for j in nbrs])
            new, v, omega = step(params, states[i], z, eta, estimates, psi, np.ones(len(nbrs), bool), goal[i])
            safe_v, safe_omega, info = safe_command(BARRIER, params.wheel_limits, poses[i], v, omega, nearby[i],
                                                    near[i], True, sc.arena)
            modified += bool(info.modified)
            commands.append((new, safe_v, safe_omega))
        states = [c[0] for c in commands]
        poses = world.step(poses, np.array([c[1] for c in commands]), np.array([c[2] for c in commands]))
        assert np.max(np.abs(poses - batch.poses[tick + 1, 0])) <= 1e-12, tick
    assert modified > 10  # the stage did act
