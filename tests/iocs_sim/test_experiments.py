"""The experiments: per-round lambda, blocks that leave early, the CMAE definitions, progress, examples, tables."""

import dataclasses

import numpy as np
import pytest
from conftest import SCENARIOS

from iocs_agent.scenario import load_scenario
from iocs_sim.batch import simulate
from iocs_sim.experiments import (
    CHECK_TICK,
    CMAE_READINGS,
    ReproduceConfig,
    experiment_b,
    experiment_c,
    lambda_metrics,
    progress_steps,
    steps_summary,
    sweep_table,
    variants_a,
)
from iocs_sim.safety_experiment import CASES, VARIANTS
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


def tiny_config(**sizes):
    return ReproduceConfig(SCENARIOS.parent, **{'rounds_a': 1, 'rounds_b': 1, 'rounds_c': 1, 'ticks': 300,
                                                'ns_c': (3,), 'nid_offsets_px': (5.0, 20.0),
                                                'c_references': ('faithful',), 'workers': 1, **sizes})


def test_progress_steps_are_the_progress_reports_of_each_experiment():
    cfg = tiny_config()
    steps = progress_steps(cfg)
    every_safety_row = sum(len(VARIANTS[variant_set]) for _, _, _, variant_set, _ in CASES)
    assert steps == {'A': 5 + 2, 'B': 2, 'C': 1, 'safety': every_safety_row}
    for label, run in (('B', experiment_b), ('C', experiment_c)):
        calls = []
        run(cfg, calls.append)
        assert calls == list(range(1, steps[label] + 1)), label
    assert progress_steps(tiny_config(c_references=('faithful', 'clipped'), ns_c=(3, 4)))['C'] == 4


def test_variants_of_a_take_their_lengths_from_the_scenario():
    cfg = tiny_config()
    sc = cfg.scenario('paper_static')
    coarse = dataclasses.replace(sc, metres_per_pixel=2 * sc.metres_per_pixel)
    for scenario in (sc, coarse):
        variants = {v.name: v for v in variants_a(cfg, scenario)}
        assert variants['nid_20px'].params.nid_offset == pytest.approx(20 * scenario.metres_per_pixel)
        assert variants['iocs_saturated'].robot_limits == scenario.robot
        assert variants['iocs_saturated'].params.wheel_limits == scenario.robot
    assert [v.name for v in variants_a(cfg, sc) if v.example] == ['iocs', 'no_iocs', 'iocs_clipped']


def test_the_example_of_b_is_the_variant_from_its_seeded_start():
    cfg = tiny_config()
    b = experiment_b(cfg)
    ex = b.examples['iocs_clipped']
    sc = b.scenario
    init = sc.initial.draw(sc.num_agents, rounds=1, seed=cfg.seed_b)
    params = dataclasses.replace(sc.control, reference='clipped')
    again = simulate(params, sc.formation, init, CHECK_TICK, sc.run.convergence_box, record=True)
    assert np.array_equal(ex.poses, again.poses[:, 0])
    assert ex.scenario is sc and list(b.variants) == ['iocs', 'iocs_clipped']


def test_steps_summary_counts_only_converged_rounds():
    assert steps_summary(np.array([-1, 100, 200, -1, 300])) == (200.0, (150.0, 250.0))
    assert steps_summary(np.array([-1, -1])) == (None, None)


def test_sweep_table_per_n_and_reference():
    item = {'n': 3, 'reference': 'faithful', 'converged': [1.0, 0.5], 'left_field': [0.0, 0.5],
            'excursion_p90_px': [0.0, 3.0], 'steps': [[100, -1], [200, 300], [300, 500]],
            **{key: [[0.0, 0.1], [0.0, 0.3], [0.0, float('nan')]] for key in CMAE_READINGS}}
    table = sweep_table([item, {**item, 'n': 4, 'reference': 'clipped'}], 'faithful')
    assert list(table) == [3]
    row = table[3]
    assert row['steps_median'] == [200.0, 400.0]  # the round that never converged (-1) is left out
    assert row['steps_q1'] == [150.0, 350.0] and row['steps_q3'] == [250.0, 450.0]
    assert row['cmae_median'] == [0.0, pytest.approx(0.2)] and row['converged'] == [1.0, 0.5]
    assert list(sweep_table([item], 'clipped')) == []
