"""The safety experiment's machinery: the starts, the rows' numbers, ratios and targets, the section."""

import dataclasses
import json

import numpy as np
import pytest
from conftest import REPO

from iocs_agent.scenario import load_scenario
from iocs_sim.batch import BatchResult, simulate
from iocs_sim.safety_experiment import (
    CASES,
    LIVENESS,
    START_GAP,
    VARIANTS,
    SafetyConfig,
    markdown,
    row_metrics,
    run_task,
    starts,
    summarise,
)
from iocs_sim.world import World, outside_distance


def test_tasks_hold_every_variant_of_every_case_once():
    cfg = SafetyConfig(REPO / 'config')
    tasks = cfg.tasks()
    expected = {(key, v.name) for key, _, _, kind, _ in CASES for v in VARIANTS[kind]}
    assert {(t[1], t[2]) for t in tasks} == expected and len(tasks) == len(expected)
    assert all(t[3] == 1000 and t[4] == 6000 for t in tasks)
    quick = cfg.quick().tasks()
    assert 0 < len(quick) <= 5 and all(t[3] <= 10 for t in quick)


@pytest.mark.parametrize('key', ['n4', 'n6', 'paper_a'])
def test_starts_are_inside_the_arena_and_apart(key):
    scenario = next(c[1] for c in CASES if c[0] == key)
    sc = load_scenario(REPO / 'config' / 'scenarios' / f'{scenario}.yaml')
    init = starts(REPO / 'config', key, 50, 3)
    assert init.shape == (50, sc.num_agents, 3)
    assert np.all(outside_distance(init[..., :2], sc.arena, margin=sc.body_radius) == 0)
    first, second = np.triu_indices(sc.num_agents, 1)
    gaps = np.linalg.norm(init[:, first, :2] - init[:, second, :2], axis=-1)
    assert gaps.min() >= 2 * sc.body_radius + START_GAP
    assert np.array_equal(starts(REPO / 'config', key, 50, 3), init)  # the same for every variant


def fake_result(converged, min_gap, excursion, stalled):
    n = len(converged)
    return BatchResult(
        converged_tick=np.array(converged), phase_ticks=np.array(converged)[:, None], ticks=np.full(n, 100),
        final_poses=np.zeros((n, 2, 3)), converged_poses=np.where(np.array(converged)[:, None, None] > 0, 0.1, np.nan)
        * np.ones((n, 2, 3)), turning=np.ones((n, 2)), excursion=np.zeros(n), min_gap=np.array(min_gap),
        body_excursion=np.array(excursion), stalled=np.array(stalled), first_stall=np.where(stalled, 50, -1),
        braked=np.zeros(n, dtype=np.int64))


def test_row_metrics_by_hand():
    res = fake_result([100, 300, -1, 200], [0.01, 0.0, 0.02, 1e-7], [0.0, 0.0, 0.05, 0.0], [False, False, True, True])
    row = row_metrics(res, 0.0, 0.02)
    assert row['converged'] == 0.75 and row['steps_median'] == 200.0 and row['steps_iqr'] == [150.0, 250.0]
    assert row['inside'] == 0.75 and row['contact_runs'] == 2  # gaps 0 and 1e-7 m count as contact
    assert row['deadlocks'] == 1 and row['stalls'] == 2  # round 3 stalled but converged
    assert row['min_gap_m']['min'] == 0.0 and row['excursion_m']['max'] == 0.05
    assert row['heading_error_rad_median'] == pytest.approx(0.1)
    assert row['seconds_simulated'] == pytest.approx(4 * 100 * 0.02)


def test_ratios_are_against_the_unsafe_row_and_targets_are_checked():
    cfg = SafetyConfig(REPO / 'config', rounds=4)
    base = {'case': 'n4', 'safety': None, 'converged': 1.0, 'inside': 0.2, 'contact_runs': 3, 'steps_median': 1000.0}
    rows = [dict(base, variant='unsafe_clipped'),
            dict(base, variant='barrier', safety={'kind': 'barrier'}, inside=1.0, contact_runs=0, steps_median=1300.0),
            dict(base, variant='barrier_turn_in_place', safety={'kind': 'barrier'}, inside=1.0, contact_runs=0,
                 steps_median=500.0, converged=0.995)]
    out = summarise(rows[::-1], cfg)
    got = {r['variant']: r for r in out['cases']['n4']['rows']}
    assert [r['variant'] for r in out['cases']['n4']['rows']] == ['unsafe_clipped', 'barrier', 'barrier_turn_in_place']
    assert got['barrier']['ratio_to_unsafe'] == pytest.approx(1.3)
    assert got['barrier']['targets'] == {'converged >= 99 %': True, 'inside 100 %': True, 'no contact': True,
                                         'median <= 1.2 x unsafe': False}
    assert all(got['barrier_turn_in_place']['targets'].values())
    assert 'targets' not in got['unsafe_clipped']
    assert set(out['cases']) == {'n4'}


def test_one_small_row_end_to_end():
    row = run_task((str(REPO / 'config'), 'n4', 'barrier_turn_in_place', 3, 400, 1))
    assert row['rounds'] == 3 and row['safety']['kind'] == 'barrier' and row['safety']['walls'] == 'point'
    assert row['contact_runs'] == 0 and row['inside'] == 1.0
    data = summarise([row], SafetyConfig(REPO / 'config', rounds=3, ticks=400))
    json.dumps(data)  # plain values only
    md = '\n'.join(markdown(data))
    assert '### N = 4' in md and '| turn in place + barrier |' in md and '3 random starts' in md
    assert dataclasses.replace(SafetyConfig(REPO / 'config'), cases=('n6',)).tasks()[0][1] == 'n6'


def test_escapes_end_a_deadlock_of_the_table():
    # Start 123 of the N = 6 table (seed 10): the first follower ends up held still beside the parked
    # leader by the barrier; with escapes off it never moves again, with them it converges.
    sc = load_scenario(REPO / 'config' / 'scenarios' / 'epuck_circle_6.yaml')
    start = starts(REPO / 'config', 'n6', 1000, 10)[123:124]
    world = World.of_scenario(sc)
    runs = {after: simulate(sc.control, sc.formation, start, 1500, sc.run.convergence_box, world=world,
                            safety=dataclasses.replace(sc.safety, escape_after=after), liveness_params=LIVENESS)
            for after in (0.0, sc.safety.escape_after)}
    stuck, escaped = runs[0.0], runs[sc.safety.escape_after]
    assert stuck.deadlocked[0] and stuck.escapes[0] == 0
    assert escaped.converged_tick[0] > 0 and escaped.escapes[0] >= 1 and escaped.first_stall[0] < 0
    assert escaped.min_gap[0] >= sc.safety.margin and escaped.body_excursion[0] == 0.0
    # Beside a start that converges first and retires (the batch keeps the others' memory by row).
    both = simulate(sc.control, sc.formation, np.concatenate((start, starts(REPO / 'config', 'n6', 1000, 10)[:1])),
                    1500, sc.run.convergence_box, world=world, safety=sc.safety)
    assert 0 < both.converged_tick[1] < both.converged_tick[0] == escaped.converged_tick[0]
    assert both.escapes[0] == escaped.escapes[0]
