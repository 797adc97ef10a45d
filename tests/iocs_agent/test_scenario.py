import math

import numpy as np
import pytest
import yaml

from iocs_agent.law import Strategy
from iocs_agent.scenario import ScenarioError, apply_overrides, load_raw, load_scenario, parse_scenario, write_resolved

MPP = 0.0025


@pytest.mark.parametrize('name', ['paper_static', 'paper_dynamic', 'circle_3', 'circle_4', 'circle_5', 'circle_6'])
def test_shipped_scenarios_load(name, scenario_path):
    sc = load_scenario(scenario_path.parent / f'{name}.yaml')
    assert sc.control.gains.k_omega == 25.0
    assert sc.num_agents == len(sc.formation.phases[0].desired)


def test_pixels_become_metres_in_one_place(scenario_path):
    sc = load_scenario(scenario_path)
    assert sc.metres_per_pixel == MPP
    assert sc.formation.phases[0].desired[0] == pytest.approx([320 * MPP, 360 * MPP])
    assert sc.control.update_step == pytest.approx(1.0 * MPP)
    assert sc.run.convergence_box == pytest.approx(6 * MPP)
    assert sc.arena.width == pytest.approx(1.6)
    assert sc.initial.x_range == pytest.approx((20 * MPP, 620 * MPP))


def test_paper_dynamic_switches_at_300(scenario_path):
    sc = load_scenario(scenario_path.parent / 'paper_dynamic.yaml')
    assert [p.start_tick for p in sc.formation.phases] == [0, 300]


def test_circle_4_is_scenario_a(scenario_path):
    a = load_scenario(scenario_path).formation.phases[0].desired
    c = load_scenario(scenario_path.parent / 'circle_4.yaml').formation.phases[0].desired
    assert c == pytest.approx(a)


def test_overrides(scenario_path):
    sc = load_scenario(scenario_path, ['control.iocs=false', 'control.strategy=nid', 'run.mode=free'])
    assert sc.control.iocs is False and sc.control.strategy is Strategy.NID and sc.run.mode == 'free'
    with pytest.raises(ScenarioError, match='section.key=value'):
        apply_overrides({}, ['novalue'])


def test_initial_draw_is_seeded_and_in_range(scenario_path):
    sc = load_scenario(scenario_path)
    a = sc.initial.draw(4, rounds=50)
    assert np.array_equal(a, sc.initial.draw(4, rounds=50))
    assert not np.array_equal(a, sc.initial.draw(4, rounds=50, seed=2))
    assert np.all(a[..., 0, 2] == 0.0)  # leader heading
    assert np.all((a[..., 0] >= 20 * MPP) & (a[..., 0] <= 620 * MPP))
    assert np.all((a[..., 2] >= -math.pi) & (a[..., 2] < math.pi))


def raw_of(scenario_path):
    return load_raw(scenario_path)


def parse(raw, scenario_path):
    return parse_scenario(raw, source='bad.yaml', base=scenario_path.parent)


@pytest.mark.parametrize(('change', 'field'), [
    (lambda r: r.__setitem__('colour', 'red'), 'colour: unknown key'),
    (lambda r: r['control'].__setitem__('lamda', 1.0), 'control.lamda: unknown key'),
    (lambda r: r.pop('phases'), 'phases: missing'),
    (lambda r: r['gains'] if False else r.__setitem__('gains', {'k_theta': 5}), 'gains.k_p_hat: missing'),
    (lambda r: r['control'].__setitem__('update_step', float('nan')), 'control.update_step: must be finite'),
    (lambda r: r['phases'][0]['desired'][1].__setitem__(0, float('inf')), r'phases\[0\].desired\[1\]\[0\]'),
    (lambda r: r.__setitem__('agents', 5), r'phases\[0\].desired: must have 5 entries'),
    (lambda r: r.__setitem__('graph', {'edges': [[1, 0], [2, 3], [3, 2]]}), 'graph: no spanning tree'),
    (lambda r: r.__setitem__('graph', {'edges': [[0, 1], [1, 0]]}), 'graph: the leader'),
    (lambda r: r['run'].__setitem__('mode', 'fast'), 'run.mode: must be one of'),
    (lambda r: r['control'].__setitem__('iocs', 'yes'), 'control.iocs: must be true or false'),
    (lambda r: r['initial'].__setitem__('poses', [[0, 0, 0]]), 'initial.poses: must have 4 entries'),
    (lambda r: r.__setitem__('gains', 'missing.yaml'), 'gains: cannot read included file'),
    (lambda r: r['run'].__setitem__('sim_collisions', 'on'), 'run.sim_collisions: must be true or false'),
    (lambda r: r.__setitem__('robot', {'axle_length': 0.05, 'max_wheel_speed': 0.1, 'body_radius': -0.01}),
     'robot.body_radius: must not be negative'),
    (lambda r: (r.__setitem__('robot', {'axle_length': 0.05, 'max_wheel_speed': 0.1}),
                r['run'].__setitem__('sim_collisions', True)), 'run.sim_collisions: needs robot.body_radius'),
])
def test_bad_scenarios_name_file_and_field(change, field, scenario_path):
    raw = raw_of(scenario_path)
    change(raw)
    with pytest.raises(ScenarioError, match=f'bad.yaml: {field}'):
        parse(raw, scenario_path)


def test_malformed_yaml_is_refused(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('name: [unclosed\n')
    with pytest.raises(ScenarioError, match='broken.yaml: not valid YAML'):
        load_scenario(path)
    with pytest.raises(ScenarioError, match='cannot read'):
        load_scenario(tmp_path / 'absent.yaml')


def test_resolved_copy_is_self_contained(scenario_path, tmp_path):
    sc = load_scenario(scenario_path, ['control.update_step=2.0'])
    out = write_resolved(sc, tmp_path / 'scenario.yaml')
    data = yaml.safe_load(out.read_text())
    assert isinstance(data['gains'], dict) and isinstance(data['robot'], dict)
    again = load_scenario(out)
    assert again.control == sc.control and again.formation.edges == sc.formation.edges


def test_initial_draw_with_a_minimum_separation(scenario_path):
    sc = load_scenario(scenario_path)
    poses = sc.initial.draw(6, rounds=20, min_separation=0.2)
    gaps = np.linalg.norm(poses[:, :, None, :2] - poses[:, None, :, :2], axis=-1)
    assert np.all(gaps[:, ~np.eye(6, dtype=bool)] >= 0.2)
    assert np.array_equal(poses, sc.initial.draw(6, rounds=20, min_separation=0.2))
    with pytest.raises(ScenarioError, match='cannot place'):
        sc.initial.draw(6, min_separation=5.0)


def test_robot_body_and_collisions(scenario_path):
    sc = load_scenario(scenario_path)
    assert sc.body_radius == pytest.approx(0.037) and not sc.run.sim_collisions  # the paper's robots are points
    assert load_scenario(scenario_path, ['run.sim_collisions=true']).run.sim_collisions
