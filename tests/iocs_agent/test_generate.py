import math

import numpy as np
import pytest
import yaml
from conftest import SCENARIOS
from hypothesis import given, settings
from hypothesis import strategies as st

from iocs_agent.formation import GRAPHS, Formation, Phase, named_graph, placement_order
from iocs_agent.generate import (
    DEFAULT_SPACING,
    SHAPES,
    circle_positions,
    circle_radius,
    fits,
    generated_scenario,
    grid_positions,
    line_positions,
    main,
    min_spacing,
    required_arena,
    shape_positions,
    smallest_gap,
    write_scenario,
)
from iocs_agent.scenario import load_scenario, parse_scenario
from iocs_sim.batch import simulate

BODY = 0.037
BOX = 0.015  # the e-puck scenarios' 6 px box at 2.5 mm/px


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(SHAPES), st.integers(1, 64), st.floats(0.05, 1.0))
def test_shapes_keep_their_spacing_and_number_from_the_leader(shape, n, spacing):
    points = shape_positions(shape, n, spacing, centre=(2.0, 1.0))
    assert points.shape == (n, 2)
    assert smallest_gap(points) >= spacing * (1 - 1e-9)
    from_leader = np.linalg.norm(points - points[0], axis=1)
    assert np.all(np.diff(from_leader) >= -1e-9)  # agent i is placed after agents nearer the leader


def test_circle_neighbours_are_one_spacing_apart():
    points = circle_positions(16, circle_radius(16, 0.15), (1.0, 1.0))
    angles = np.sort(np.arctan2(points[:, 1] - 1.0, points[:, 0] - 1.0))
    ring = np.stack((np.cos(angles), np.sin(angles)), axis=1) * circle_radius(16, 0.15)
    chords = np.linalg.norm(np.diff(np.vstack((ring, ring[:1])), axis=0), axis=1)
    assert chords == pytest.approx(np.full(16, 0.15))
    assert points[0] == pytest.approx([1.0, 1.0 + circle_radius(16, 0.15)])  # the leader on top, as scenario C


def test_grid_and_line_put_the_leader_in_the_middle():
    grid = grid_positions(9, 0.2, (1.0, 1.0))
    assert grid[0] == pytest.approx([1.0, 1.0])
    assert sorted(np.round(grid[:, 0], 9)) == sorted([0.8, 1.0, 1.2] * 3)
    line = line_positions(5, 0.2)
    assert line[0] == pytest.approx([0.0, 0.0])
    assert sorted(line[:, 0].round(9)) == pytest.approx([-0.4, -0.2, 0.0, 0.2, 0.4])
    partial = grid_positions(7, 1.0)  # 3 columns, the last row of one centred
    assert len({tuple(p) for p in partial.round(9)}) == 7
    assert sorted(set(partial[:, 0].round(9))) == [-1.0, 0.0, 1.0]
    wide = grid_positions(64, 0.15, aspect=4 / 3)  # the 1.6 x 1.2 m table: 10 columns, 7 rows
    assert np.ptp(wide, axis=0) == pytest.approx([1.35, 0.9])


def test_min_spacing_keeps_converged_bodies_apart():
    closest = min_spacing(BODY, BOX)
    assert closest == pytest.approx(0.074 + 2 * math.sqrt(2) * 0.015)
    # two robots at the worst corners of their boxes just touch
    a = np.array([0.0, 0.0]) + [BOX, BOX]
    b = np.array([closest / math.sqrt(2), closest / math.sqrt(2)]) - [BOX, BOX]
    assert np.linalg.norm(b - a) == pytest.approx(2 * BODY)
    assert DEFAULT_SPACING > closest


def test_required_arena_and_fits():
    points = np.array([[0.5, 0.5], [1.5, 0.9]])
    assert required_arena(points, 0.1) == pytest.approx((1.2, 0.6))
    assert fits(points, 1.6, 1.0, 0.1)
    assert not fits(points, 1.55, 1.0, 0.1)


@pytest.mark.parametrize('shape', SHAPES)
@pytest.mark.parametrize('n', [2, 16, 64])
def test_generated_scenarios_parse_fit_their_arena_and_keep_spacing(shape, n):
    raw = generated_scenario(shape, n, 'layered_tree', 'epuck_static')
    sc = parse_scenario(raw, source='generated.yaml', base=SCENARIOS)
    desired = sc.formation.phases[0].desired
    assert sc.num_agents == n and desired.shape == (n, 2)
    assert sc.formation.edges == named_graph('layered_tree', desired)
    assert placement_order(n, sc.formation.edges)[:2] == (0, 1)  # agent 1 is the first follower
    assert smallest_gap(desired) >= DEFAULT_SPACING - 1e-6
    assert fits(desired, sc.arena.width, sc.arena.height, sc.body_radius + 0.05 - 1e-6)
    assert sc.arena.width >= 1.6 - 1e-9 and sc.arena.height >= 1.2 - 1e-9  # never smaller than the base's
    assert sc.initial.x_range == pytest.approx((BODY, sc.arena.width - BODY))
    # everything else comes from the base
    base = load_scenario(SCENARIOS / 'epuck_static.yaml')
    assert sc.control == base.control and sc.robot == base.robot and sc.run == base.run
    assert raw['units'] == 'px'  # written in the base's units


def test_the_base_arena_is_refused_when_too_small():
    with pytest.raises(ValueError, match=r'circle of 64 agents 0.15 m apart needs an arena of at least 3.2\d x 3.2\d'):
        generated_scenario('circle', 64, base='epuck_static', arena='base')
    raw = generated_scenario('grid', 64, base='epuck_static', arena='base')  # 10 x 7 at 0.15 m fits 1.6 x 1.2
    sc = parse_scenario(raw, base=SCENARIOS)
    assert (sc.arena.width, sc.arena.height) == pytest.approx((1.6, 1.2))
    raw = generated_scenario('line', 4, base='epuck_static', arena=(2.0, 0.5))
    assert parse_scenario(raw, base=SCENARIOS).arena.width == pytest.approx(2.0)


@pytest.mark.parametrize(('kwargs', 'message'), [
    (dict(shape='star'), 'unknown shape'),
    (dict(graph='ring'), 'unknown graph'),
    (dict(spacing=0.1), 'below 0.116 m'),
    (dict(arena='huge'), 'arena must be'),
])
def test_bad_requests_are_refused(kwargs, message):
    args = dict(shape='circle', num_agents=8, graph='star', base='epuck_static') | kwargs
    with pytest.raises(ValueError, match=message):
        generated_scenario(**args)


def test_a_metre_base_is_written_in_metres(tmp_path):
    raw = yaml.safe_load((SCENARIOS / 'epuck_static.yaml').read_text())
    desired = [[0.2 * k + 0.5, 0.6] for k in range(4)]  # bodies apart: the scenario refuses overlapping places
    raw.update(units='m', arena={'width': 1.6, 'height': 1.2}, phases=[{'start_tick': 0, 'desired': desired}])
    raw['initial'] = {'seed': 3}
    raw['run'] = {**raw['run'], 'convergence_box': 0.015}
    raw['control'] = {**raw['control'], 'dead_zone': 0.0015}  # the base's 0.6 px
    out = generated_scenario('line', 5, 'star', raw, spacing=0.2)
    assert out['units'] == 'm'
    assert sorted(x for x, _ in out['phases'][0]['desired']) == pytest.approx([0.4, 0.6, 0.8, 1.0, 1.2])


def test_written_scenarios_load_from_another_folder(tmp_path):
    path = write_scenario(generated_scenario('grid', 9, 'nearest_predecessors', folder=tmp_path), tmp_path / 'g.yaml')
    assert path.read_text().startswith('# 9 agents on a grid')
    sc = load_scenario(path)
    assert sc.num_agents == 9 and sc.control.gains.k_omega == 25.0


def test_command_line(tmp_path, capsys):
    main(['circle', '8', '--graph', 'binary_tree', '-o', str(tmp_path / 'c8.yaml')])
    assert load_scenario(tmp_path / 'c8.yaml').formation.edges == named_graph(
        'binary_tree', np.zeros((8, 2)))
    with pytest.raises(SystemExit) as exc:
        main(['circle', '8', '--spacing', '0.05', '-o', str(tmp_path / 'x.yaml')])
    assert exc.value.code == 2 and 'below' in capsys.readouterr().err
    assert not (tmp_path / 'x.yaml').exists()


@pytest.mark.parametrize(('file', 'shape', 'n', 'graph'), [
    ('epuck_circle_16', 'circle', 16, 'layered_tree'),
    ('epuck_grid_16', 'grid', 16, 'layered_tree'),
    ('epuck_circle_64', 'circle', 64, 'layered_tree'),
    ('epuck_grid_64', 'grid', 64, 'layered_tree'),
])
def test_shipped_generated_scenarios_are_what_the_generator_gives(file, shape, n, graph):
    shipped = yaml.safe_load((SCENARIOS / f'{file}.yaml').read_text())
    assert shipped == generated_scenario(shape, n, graph, 'epuck_static', name=file)
    assert load_scenario(SCENARIOS / f'{file}.yaml').num_agents == n


def test_every_graph_name_generates_a_valid_scenario():
    for graph in GRAPHS:
        sc = parse_scenario(generated_scenario('circle', 12, graph), base=SCENARIOS)
        assert sc.formation.edges == named_graph(graph, sc.formation.phases[0].desired)


def test_sixteen_agents_converge_with_the_tree_where_the_chain_lags():
    """Batch, the paper's plane (clipped eq. 21, circle of radius 200 px, method.md 9), 6 starts."""
    sc = load_scenario(SCENARIOS / 'paper_static.yaml', ['control.reference=clipped'])
    mpp = sc.metres_per_pixel
    desired = circle_positions(16, 200 * mpp, (320 * mpp, 240 * mpp))
    starts = sc.initial.draw(16, rounds=6, seed=5)
    ticks = {}
    for graph in ('layered_tree', 'two_predecessor'):
        formation = Formation(16, named_graph(graph, desired), (Phase(0, desired),))
        result = simulate(sc.control, formation, starts, 800, sc.run.convergence_box)
        ticks[graph] = np.where(result.converged_tick > 0, result.converged_tick, np.inf)
    assert np.all(np.isfinite(ticks['layered_tree'])), ticks
    assert np.median(ticks['two_predecessor']) > np.max(ticks['layered_tree']), ticks
