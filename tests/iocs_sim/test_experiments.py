"""The sweep machinery: per-round lambda, blocks that leave early, and the CMAE definitions."""

import dataclasses

import numpy as np
import pytest
from conftest import SCENARIOS

from iocs_agent.scenario import load_scenario
from iocs_sim.batch import simulate
from iocs_sim.experiments import lambda_metrics
from iocs_sim.world import World


@pytest.fixture(scope='module')
def circle3():
    return load_scenario(SCENARIOS / 'circle_3.yaml')


def test_per_round_lambda_equals_one_run_per_lambda(circle3):
    sc = circle3
    init = sc.initial.draw(3, rounds=4, seed=5)
    lams = np.array([0.25, 2.0]) * sc.metres_per_pixel
    together = simulate(sc.control, sc.formation, np.repeat(init, 2, axis=0), 1000, sc.run.convergence_box,
                        update_step=np.tile(lams, 4), group_size=2)
    for k, lam in enumerate(lams):
        alone = simulate(dataclasses.replace(sc.control, update_step=float(lam)), sc.formation, init, 1000,
                         sc.run.convergence_box)
        assert np.array_equal(together.converged_tick[k::2], alone.converged_tick)
        assert np.allclose(together.turning[k::2], alone.turning, rtol=0, atol=1e-12)


def test_leaving_early_does_not_change_the_results(circle3):
    sc = circle3
    init = sc.initial.draw(3, rounds=30, seed=6)
    world = World(sc.control.dt, arena=sc.arena)
    early = simulate(sc.control, sc.formation, init, 1200, sc.run.convergence_box, world=world)
    full = simulate(sc.control, sc.formation, init, 1200, sc.run.convergence_box, world=world,
                    stop_when_converged=False)
    assert np.array_equal(early.converged_tick, full.converged_tick)
    assert np.array_equal(early.turning, full.turning)
    ok = early.converged_tick > 0
    assert np.array_equal(early.converged_poses[ok], full.converged_poses[ok])
    assert np.all(early.ticks[ok] <= full.ticks[ok])
    assert early.ticks.sum() < full.ticks.sum()  # it really left early


def test_cmae_is_zero_against_itself_and_positive_otherwise(circle3):
    sc = circle3
    init = np.repeat(sc.initial.draw(3, rounds=5, seed=7), 3, axis=0)
    lams = np.tile(np.array([0.25, 0.25, 2.0]) * sc.metres_per_pixel, 5)
    res = simulate(sc.control, sc.formation, init, 1500, sc.run.convergence_box, update_step=lams, group_size=3,
                   compare_to_first=True)
    m = lambda_metrics(res, 5, 3, sc.control.dt, sc.metres_per_pixel)
    for key in ('cmae', 'cmae_aligned', 'cmae_literal', 'heading_record'):
        values = np.array(m[key])
        assert np.all(values[:, :2] == 0.0), key  # the same lambda as the reference
        assert np.all(values[:, 2] > 0.0), key
    # Primary CMAE by hand: mean over agents of |W(ref) - W(lambda)|, W = turning / T.
    conv = res.converged_tick.reshape(5, 3)
    w = res.turning.reshape(5, 3, 3) / (conv[..., None] * sc.control.dt)
    assert np.array(m['cmae'])[:, 2] == pytest.approx(np.abs(w[:, 0] - w[:, 2]).mean(axis=-1))


def test_turning_is_the_sum_of_omega_until_convergence(circle3):
    sc = circle3
    init = sc.initial.draw(3, rounds=2, seed=8)
    rec = simulate(sc.control, sc.formation, init, 800, sc.run.convergence_box, record=True)
    res = simulate(sc.control, sc.formation, init, 800, sc.run.convergence_box)
    for r in range(2):
        k = res.converged_tick[r]
        assert k > 0
        expected = np.abs(rec.commands[:k, r, :, 1]).sum(axis=0) * sc.control.dt
        assert res.turning[r] == pytest.approx(expected)
