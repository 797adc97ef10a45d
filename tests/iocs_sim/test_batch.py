"""Scenario A in the batch simulator: the paper's with/without IOCS comparison (method.md 4, 8)."""

import dataclasses

import numpy as np
import pytest

from iocs_agent.formation import Formation, Phase
from iocs_agent.scenario import load_scenario
from iocs_sim.batch import simulate
from iocs_sim.world import World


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
