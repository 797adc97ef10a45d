import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from iocs_agent import yamlsafe
from iocs_agent.formation import named_graph, placement_order
from iocs_agent.law import Strategy
from iocs_agent.scenario import (
    ScenarioError,
    apply_overrides,
    load_raw,
    load_scenario,
    parse_scenario,
    resolved_yaml,
    scenario_from_yaml,
    write_resolved,
)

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
    (lambda r: r.__setitem__('gains', 'missing.yaml'), 'gains: included file .*missing.yaml: cannot read'),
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
    expected = "broken.yaml: line 2, column 1: not valid YAML: (did not find )?expected ',' or ']'"  # libyaml or not
    with pytest.raises(ScenarioError, match=expected):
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


# --- Issue 12: scenario files that used to crash, hang, echo or pass silently -------------------

REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.fixture
def tree(tmp_path):
    """A user's own config tree laid out like the repository's: scenarios/, gains/, robots/, graphs/."""
    root = tmp_path / 'config'
    for sub in ('scenarios', 'gains', 'robots', 'graphs'):
        shutil.copytree(REPO_CONFIG / sub, root / sub)
    return root


def write(tree, text, name='bad.yaml'):
    path = tree / 'scenarios' / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def refused(path, *overrides, **kw):
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides, **kw)
    message = str(info.value)
    assert '\n' not in message and str(path) in message and len(message) < 300 + len(str(path)), message
    return message


def test_a_users_tree_laid_out_like_config_loads(tree):
    sc = load_scenario(tree / 'scenarios' / 'paper_dynamic.yaml')
    assert sc.control.gains.k_omega == 25.0 and sc.body_radius == pytest.approx(0.037)


def test_deep_nesting_is_refused_before_python_recurses(tree):
    # libyaml stops flow nesting itself at 1000 levels; the composer stops every kind at 32.
    path = write(tree, 'name: ' + '[' * 100_000 + '\n')
    assert re.search(r'line 1, column (39: nested deeper than 32 levels|1006: .*exceeded maximum nesting depth)',
                     refused(path))
    path = write(tree, ''.join(' ' * i + f'k{i}:\n' for i in range(200)))
    assert 'line 32, column 32: nested deeper than 32 levels' in refused(path)
    path = write(tree, 'name: ' + '[' * 40 + ']' * 40 + '\n')
    assert 'line 1, column 38: nested deeper than 32 levels' in refused(path)


SAMPLES = [  # (text, the error's position and message, or None: loads)
    ('[' * 100_000, r'line 1, column (33: nested deeper than 32 levels|1001: .*exceeded maximum nesting depth)'),
    ('- ' * 60_000, 'line 1, column 65: nested deeper than 32 levels'),
    ('x: [' + '0, ' * 25_000 + ']', 'line 1, column 59996: more than 20000 values'),
    ('\n'.join(['l0: &l0 [x, x, x, x, x, x, x, x, x]'] + [f'l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']'
                                                          for i in range(1, 9)]),
     'line 5, column 5: more than 20000 values \\(aliases expanded\\)'),
    ('&a [*a]', 'line 1, column 1: an alias refers to a collection that contains it'),
    ('a: &a 1\nb: [' + ', '.join(['*a'] * 101) + ']', 'line 2, column 405: more than 100 aliases'),
    ('a: 1\nb: 2\na: 3', "line 3, column 1: duplicate key 'a' \\(first at line 1\\)"),
    ('b: &b {x: 1}\nd: {<<: *b, x: 3}', None),
    ('é: \x07', 'line 1, column 4: character U\\+0007 is not allowed in YAML'),
    ('x: a\udcffb', 'line 1, column 5: not UTF-8 text'),
    ('x: ' + '1' * 5000, r'line 1, column 4: cannot read this int value \(Exceeds the limit \(4300 digits\)'),
    ('x: 2001-13-45', r'line 1, column 4: cannot read this timestamp value \(month must be in 1..12\)'),
    ('x: !!python/object/apply:os.system [ls]', 'line 1, column 4: could not determine a constructor'),
    ('a: 1\n---\nb: 2', 'line 2, column 1: but found another document'),
    ('x: [1e-9, 2E5, -3e+2, .5e3, 1_0e1, 1.0e-6, e5, 0x1e5]', None),
]


@pytest.mark.parametrize('loader', [yamlsafe.BoundedLoader, yamlsafe.PythonBoundedLoader],
                         ids=['libyaml' if yamlsafe.CParser else 'python', 'python'])
@pytest.mark.parametrize(('text', 'error'), SAMPLES, ids=range(len(SAMPLES)))
def test_both_event_sources_apply_the_limits(loader, text, error):
    if error is None:
        data = yamlsafe.load(text, loader=loader)
        if 'x' in data:
            assert data['x'] == [1e-9, 2e5, -300.0, 500.0, 100.0, 1e-6, 'e5', 0x1e5]
        else:
            assert data == {'b': {'x': 1}, 'd': {'x': 3}}
        return
    with pytest.raises(yamlsafe.YamlError) as info:
        yamlsafe.load(text, loader=loader)
    assert re.match(error, str(info.value)), str(info.value)
    assert '\n' not in str(info.value) and len(str(info.value)) < 200


def test_an_alias_bomb_under_a_known_key_is_refused_without_expanding(tree):
    lines = ['l0: &l0 [x, x, x, x, x, x, x, x, x]']
    lines += [f'l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']' for i in range(1, 9)]
    text = (tree / 'scenarios' / 'paper_static.yaml').read_text()
    path = write(tree, '\n'.join(lines) + '\n' + text.replace('description: Paper', 'description: *l8\nx: Paper'))
    assert 'more than 20000 values (aliases expanded)' in refused(path)
    # Within the limits, the expanded value (4 levels, 16k values) is quoted briefly, not expanded.
    levels = ['&l0 [x, x, x, x, x, x, x, x, x]']
    levels += [f'&l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']' for i in range(1, 4)]
    path = write(tree, re.sub('^description: .*$', f'description: [{", ".join(levels)}]', text, flags=re.M))
    message = refused(path)
    assert re.search(r"description: must be a string, got \[\['x', 'x', 'x', 'x', 'x', 'x', \.\.\.\], \[", message)
    assert len(message) < 120 + len(str(path))
    assert 'refers to a collection that contains it' in refused(write(tree, text + 'x: &a [*a]\n'))
    assert 'more than 100 aliases' in refused(write(tree, 'a: &a 1\nb: [' + ', '.join(['*a'] * 101) + ']\n'))


def test_a_large_value_is_refused_by_size_and_never_echoed(tree):
    text = (tree / 'scenarios' / 'paper_static.yaml').read_text()
    message = refused(write(tree, text.replace('name: paper_static', 'name: ' + 'x' * 2_000_000)))
    assert '(file): is larger than the limit of 131072 bytes' in message
    message = refused(write(tree, text.replace('agents: 4', 'agents: ' + 'y' * 100_000)))
    assert "agents: must be an integer, got 'yyyy" in message and len(message) < 200 + len(str(tree))


def test_non_utf8_names_the_file_and_the_line(tree):
    text = (tree / 'scenarios' / 'paper_static.yaml').read_bytes().replace(b'name: paper', b'name: p\xffaper')
    assert 'line 2, column 8: not UTF-8 text (byte 0xff at offset 85)' in refused(write(tree, text))
    assert 'line 1, column 4: character U+0000 is not allowed' in refused(write(tree, 'x: \0'))


def test_a_duplicate_key_is_refused_with_both_lines(tree):
    text = (tree / 'scenarios' / 'paper_static.yaml').read_text()
    message = refused(write(tree, text + 'control: {dt: 0.5}\n'))
    assert "line 37, column 1: duplicate key 'control' (first at line 15)" in message
    # A key given again over a merged mapping is not a duplicate.
    merged = text.replace('arena: {width: 640, height: 480, enforce_bounds: false}',
                          'arena: {<<: {width: 100, height: 480}, width: 640}')
    assert load_scenario(write(tree, merged)).arena.width == pytest.approx(1.6)


@pytest.mark.parametrize('value', ['1e-9', '2E5', '-3e+2', '1.5e-7'])
def test_numbers_with_an_exponent_are_numbers(scenario_path, value):
    raw = apply_overrides(load_raw(scenario_path), [f'control.dead_zone={value}'])
    assert raw['control']['dead_zone'] == float(value)
    assert load_scenario(scenario_path, ['control.dead_zone=1e-6']).control.dead_zone == pytest.approx(2.5e-9)


def test_a_string_that_looks_like_a_number_stays_a_string_in_the_resolved_copy(scenario_path, tmp_path):
    sc = load_scenario(scenario_path, ['description="1e5"'])
    assert sc.raw['description'] == '1e5'
    again = load_scenario(write_resolved(sc, tmp_path / 'scenario.yaml'))
    assert again.raw['description'] == '1e5'


def test_includes_must_be_regular_files(tree):
    fifo = tree / 'gains' / 'fifo.yaml'
    os.mkfifo(fifo)
    path = tree / 'scenarios' / 'paper_static.yaml'
    assert 'gains: included file' in refused(path, 'gains=../gains/fifo.yaml')
    assert 'fifo.yaml: is a FIFO, not a regular file' in refused(path, 'gains=../gains/fifo.yaml')
    assert 'is a directory' in refused(path, 'gains=../gains')
    message = refused(path, 'gains=/dev/zero', include_root='/')
    assert 'gains: included file /dev/zero: is a character device, not a regular file' in message
    (tree / 'gains' / 'huge.yaml').write_bytes(b'k_theta: 5\n' + b'#' * (1 << 17))
    assert 'huge.yaml: is larger than the limit of 131072 bytes' in refused(path, 'gains=../gains/huge.yaml')


def test_the_scenario_file_itself_must_be_a_regular_file(tree):
    fifo = tree / 'scenarios' / 'fifo.yaml'
    os.mkfifo(fifo)
    assert '(file): is a FIFO, not a regular file' in refused(fifo)
    assert '(file): is a character device' in refused(Path('/dev/zero'))


def test_includes_stay_in_the_config_tree_and_never_echo_content(tree, tmp_path):
    secret = tmp_path / 'secret.txt'
    secret.write_text('root:$6$TOPSECRET:19000:0:99999:7\n')
    path = tree / 'scenarios' / 'paper_static.yaml'
    message = refused(path, f'gains={secret}')
    assert f'gains: included file {secret} is outside the config tree {tree}' in message
    assert 'TOPSECRET' not in message
    assert 'outside the config tree' in refused(path, 'gains=../../secret.txt')
    message = refused(path, f'gains={secret}', include_root='/')
    assert message.endswith('must hold a mapping, got a string (set by --set gains)') and 'TOPSECRET' not in message
    secret.write_text('root:$6$TOPSECRET:19000:0:99999:7:::\n')  # /etc/shadow: a mapping of one odd key
    message = refused(path, f'gains={secret}', include_root='/')
    assert 'gains: a key that is not a name (allowed: k_omega' in message and 'TOPSECRET' not in message
    secret.write_text('k_theta: *TOPSECRET\n')
    message = refused(path, f'gains={secret}', include_root=tmp_path)
    assert re.search(r'line 1, column 10: found undefined alias( …)? \(set by --set gains\)$', message)
    assert 'TOPSECRET' not in message
    (tree / 'gains' / 'link.yaml').symlink_to(secret)
    assert 'outside the config tree' in refused(path, 'gains=../gains/link.yaml')
    # The repository's own config/ may be included from anywhere (tests and users point at it).
    own = write(tree, path.read_text().replace('../gains/table1.yaml', str(REPO_CONFIG / 'gains' / 'table1.yaml')),
                'own.yaml')
    assert load_scenario(own).control.gains.k_omega == 25.0


def test_a_recorded_scenario_includes_nothing(scenario_path):
    text = scenario_path.read_text()
    with pytest.raises(ScenarioError, match="<scenario>: gains: names a file .*must be self-contained"):
        scenario_from_yaml(text)
    sc = load_scenario(scenario_path)
    assert scenario_from_yaml(resolved_yaml(sc)).control == sc.control


def test_overrides_are_bounded_and_named(scenario_path):
    path = str(scenario_path)
    with pytest.raises(ScenarioError, match=r"--set 'a.b.c=1': an override must look like section.key=value"):
        load_scenario(scenario_path, ['a.b.c=1'])
    with pytest.raises(ScenarioError, match=r'--set control.dt: value: line \d, column \d: not valid YAML'):
        load_scenario(scenario_path, ['control.dt=[1'])
    with pytest.raises(ScenarioError) as info:
        load_scenario(scenario_path, ['control.dt=' + '[' * 50_000])
    assert re.match(f'{re.escape(path)}: --set control.dt: value: line 1, column (33|1001): .*nest', str(info.value))
    with pytest.raises(ScenarioError, match='gains is not a section here'):
        load_scenario(scenario_path, ['gains.k_p=1'])


@pytest.mark.parametrize(('override', 'message'), [
    ('phases=[{start_tick: 0, desired: [[320, 360], [200, 240], [320, 120], [700, 240]]}]',
     r'phases\[0\].desired\[3\]: \(700 px, 240 px\) is outside the arena \[0, 640 px\] x \[0, 480 px\]'),
    ('phases=[{start_tick: 0, desired: [[320, 360], [320, 360], [320, 360], [320, 360]]}]',
     r'phases\[0\].desired: agents 0 and 1 are 0 px apart, closer than the robot body diameter'),
    ('phases=[{start_tick: 0, desired: [[320, 360], [200, 240], [320, 120], [320, 140]]}]',
     r'phases\[0\].desired: agents 2 and 3 are 20 px apart, closer than the robot body diameter'),
    ('run.convergence_box=1e9', r"run.convergence_box: 1e\+09 px is larger than 10% of the arena's shorter side"),
    ('run.convergence_box=49', r"run.convergence_box: 49 px is larger than 10% of the arena's shorter side \(48 px\)"),
    ('control.dt=1e9', r'control.dt: must be between 0.001 and 1 s \(a control period\), got 1e\+09'),
    ('control.dt=1e-9', r'control.dt: must be between 0.001 and 1 s'),
    ('run.max_ticks=100000000', r'run.max_ticks: must be at most 10000000'),
    ('phases=[{start_tick: 0, desired: [[320, 360], [200, 240], [320, 120], [440, 240]]}, '
     '{start_tick: 9999000, desired: [[320, 360], [200, 240], [320, 120], [440, 240]]}]',
     r'run.max_ticks: the run would last 10002000 ticks \(the last phase starts at tick 9999000\)'),
    ('phases=[{start_tick: 0, desired: [[320, 360], [200, 240], [320, 120], [440, 240]]}, '
     '{start_tick: 100000000, desired: [[320, 360], [200, 240], [320, 120], [440, 240]]}]',
     r'phases\[1\].start_tick: must be at most 10000000'),
    ('initial.x_range=[-20, 620]', r'initial.x_range: \[-20 px, 620 px\] is not inside the arena \[0, 640 px\]'),
    ('initial.y_range=[20, 4800]', r'initial.y_range: \[20 px, 4800 px\] is not inside the arena \[0, 480 px\]'),
    ('agents=1000', 'agents: must be at most 100'),
    ('initial.leader_heading=90', r'initial.leader_heading: 90 rad is more than 2 pi \(an angle in degrees'),
    ('desired_heading=-7', 'desired_heading: -7 rad is more than 2 pi'),
    ('arena={width: 1e9, height: 480}', 'arena.width: 1e\\+09 px is larger than 1000 m'),
    ('control.dead_zone=6', r'control.dead_zone: 6 px is not smaller than run.convergence_box \(6 px\)'),
    ('name=../../etc', r"name: must be 1 to 80 letters, digits, _ . \+ - \(it names the run .*, got '../../etc'"),
    ('metres_per_pixel=1e400', "metres_per_pixel: must be finite, got inf"),
    ('agents=' + '9' * 400, r'agents: must be at most 100, got 9999'),
    ('control.update_step=' + '9' * 400, 'control.update_step: must be finite, got 9999'),
    ('robot={axle_length: 0.05, max_wheel_speed: 0.1, wheel_diameter: [1]}',
     r'robot.wheel_diameter: must be a number, got \[1\]'),
])
def test_implausible_values_are_refused(scenario_path, override, message):
    with pytest.raises(ScenarioError, match=f'paper_static.yaml: {message}'):
        load_scenario(scenario_path, [override])


def test_free_runs_must_reach_every_phase_and_keep_commands_between_ticks(scenario_path):
    dynamic = scenario_path.parent / 'paper_dynamic.yaml'
    assert load_scenario(dynamic, ['run.mode=free']).formation.phases[1].start_tick == 300
    assert load_scenario(dynamic, ['run.wall_timeout=5']).run.wall_timeout == 5  # lock-step: speed unknown
    with pytest.raises(ScenarioError, match=r'phases\[1\].start_tick: starts at 6 s, after run.wall_timeout \(5 s\)'):
        load_scenario(dynamic, ['run.mode=free', 'run.wall_timeout=5'])
    with pytest.raises(ScenarioError, match=r'run.command_timeout: 0.03 s is shorter than two control periods'):
        load_scenario(scenario_path, ['run.mode=free', 'run.command_timeout=0.03'])
    assert load_scenario(scenario_path, ['run.command_timeout=0.03']).run.command_timeout == 0.03


def test_point_robots_may_be_close_but_not_on_one_point(scenario_path):
    points = "robot={axle_length: 0.053, max_wheel_speed: 0.1288}"
    close = 'phases=[{start_tick: 0, desired: [[320, 360], [200, 240], [320, 120], [320, 121]]}]'
    assert load_scenario(scenario_path, [points, close]).body_radius == 0.0
    same = 'phases=[{start_tick: 0, desired: [[320, 360], [200, 240], [320, 120], [320, 120]]}]'
    with pytest.raises(ScenarioError, match=r'phases\[0\].desired: agents 2 and 3 are 0 px apart, on the same point'):
        load_scenario(scenario_path, [points, same])


def test_the_arena_border_is_inside(scenario_path):
    corner = 'phases=[{start_tick: 0, desired: [[0, 0], [640, 480], [0, 480], [640, 0]]}]'
    assert load_scenario(scenario_path, [corner, 'initial.x_range=[0, 640]']).initial.x_range == pytest.approx((0, 1.6))


@pytest.mark.parametrize('graph', ['two_predecessor', 'star', 'binary_tree', 'layered_tree', 'nearest_predecessors'])
def test_a_graph_can_be_named_and_is_generated_from_the_first_phase(graph):
    sc = load_scenario(REPO_CONFIG / 'scenarios' / 'circle_6.yaml', [f'graph={graph}'])
    assert sc.formation.edges == named_graph(graph, sc.formation.phases[0].desired)
    assert placement_order(6, sc.formation.edges)[0] == 0


def test_an_unknown_graph_name_lists_the_known_ones():
    with pytest.raises(ScenarioError, match="graph: unknown graph 'lattice': one of two_predecessor, star"):
        load_scenario(REPO_CONFIG / 'scenarios' / 'circle_6.yaml', ['graph=lattice'])


def test_many_robots_are_drawn_apart_even_when_no_whole_draw_is():
    sc = load_scenario(REPO_CONFIG / 'scenarios' / 'epuck_grid_64.yaml')
    poses = sc.initial.draw(64, min_separation=0.074)
    gaps = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))[np.triu_indices(64, 1)]
    assert gaps.min() >= 0.074
    assert np.all((poses[:, 0] >= sc.initial.x_range[0]) & (poses[:, 0] <= sc.initial.x_range[1]))
    assert np.array_equal(poses, sc.initial.draw(64, min_separation=0.074))  # the same seed, the same start


def test_the_chance_of_a_whole_separated_draw_is_estimated_from_the_discs_it_must_miss():
    sc = load_scenario(REPO_CONFIG / 'scenarios' / 'epuck_grid_64.yaml')
    area = np.ptp(sc.initial.x_range) * np.ptp(sc.initial.y_range)
    disc = np.pi * 0.074 ** 2 / area
    assert sc.initial._whole_draw_chance(2, 0.074) == pytest.approx(1 - disc)
    assert sc.initial._whole_draw_chance(3, 0.074) == pytest.approx((1 - disc) * (1 - 2 * disc))
    assert sc.initial._whole_draw_chance(64, 0.074) < 1e-10  # hopeless: robots are moved one by one at once
    assert sc.initial._whole_draw_chance(64, 0.0) == 1.0


def test_the_safety_section_is_read_in_the_files_units_escapes_included(scenario_path):
    raw = raw_of(scenario_path)  # the paper's scenario A, in pixels
    raw['control']['safety'] = 'barrier'
    raw['safety'] = {'margin': 4, 'escape_after': 2, 'escape_for': 0.5, 'escape_speed': 10}
    sc = parse(raw, scenario_path)
    mpp = sc.metres_per_pixel
    assert sc.safety.kind == 'barrier' and sc.safety.margin == pytest.approx(4 * mpp)
    assert (sc.safety.escape_after, sc.safety.escape_for) == (2.0, 0.5)
    assert sc.safety.escape_speed == pytest.approx(10 * mpp)  # px/s -> m/s
    raw['safety']['escape_after'] = 0  # never escape: allowed
    assert parse(raw, scenario_path).safety.escape_after == 0.0
    for key, value, message in (('escape_for', 0, 'must be positive'), ('escape_after', -1, 'must not be negative'),
                                ('escape_speed', 'fast', 'must be a number')):
        bad = {**raw['safety'], key: value}
        with pytest.raises(ScenarioError, match=f'bad.yaml: safety.{key}: {message}'):
            parse({**raw, 'safety': bad}, scenario_path)


def test_an_error_in_a_value_set_on_the_command_line_names_the_override(scenario_path):
    message = refused(scenario_path, 'run.max_ticks=5', 'control.dt=-1')
    assert message.endswith('control.dt: must be positive, got -1 (set by --set control.dt)'), message
    assert 'run.max_ticks' not in message  # only the override of the field in error
    # The top-level safety include is not the safety stage: the error says which key was meant.
    message = refused(scenario_path, 'safety=none')
    assert message.endswith('(set by --set safety; did you mean --set control.safety=...?)'), message
