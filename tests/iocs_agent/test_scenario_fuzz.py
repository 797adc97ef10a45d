"""Fuzzing the scenario loader with malformed versions of the repository's own scenario files.

Every generated file must either be refused with a :class:`ScenarioError` whose message is one line,
starts with the file's name and is short, or load into a plausible scenario (the documented bounds
of docs/scenarios.md, restated here). Nothing else may escape (RecursionError, MemoryError,
KeyError, TypeError, ...), and no example may take more than 2 s of CPU time (CPU, not wall time,
so that the test holds on a loaded machine; a blocking read would hang the test, and the
subprocess checks at the end catch that with a timeout).
"""

from __future__ import annotations

import copy
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from iocs_agent.scenario import Scenario, ScenarioError, load_scenario, resolved_yaml, scenario_from_yaml

REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config'
BASES = sorted((REPO_CONFIG / 'scenarios').glob('*.yaml'))
BASE_TEXT = {p.name: p.read_bytes() for p in BASES}
BASE_RAW = {name: yaml.safe_load(text) for name, text in BASE_TEXT.items()}
EXAMPLES = 1000
CPU_LIMIT = 2.0  # s per example, what issue 12 asks
STATS = {'refused': 0, 'loaded': 0, 'cpu_max': 0.0, 'cpu_total': 0.0}


@pytest.fixture(scope='module')
def tree(tmp_path_factory):
    """A copy of config/ with bad files to include: a FIFO, a directory, a link to /dev/zero, ..."""
    root = tmp_path_factory.mktemp('fuzz') / 'config'
    for sub in ('scenarios', 'gains', 'robots', 'graphs'):
        shutil.copytree(REPO_CONFIG / sub, root / sub)
    bad = root / 'bad'
    bad.mkdir()
    os.mkfifo(bad / 'fifo.yaml')
    (bad / 'dir.yaml').mkdir()
    (bad / 'zero.yaml').symlink_to('/dev/zero')
    (bad / 'huge.yaml').write_bytes(b'k_theta: 5.0\n' + b'# padding\n' * 14_000)
    (bad / 'binary.yaml').write_bytes(bytes(range(256)) * 4)
    (bad / 'list.yaml').write_text('- 1\n- 2\n')
    (bad / 'empty.yaml').write_text('')
    (bad / 'bomb.yaml').write_text(_bomb(9) + 'k_theta: *l8\n')
    (bad / 'dup.yaml').write_text('k_theta: 5.0\nk_theta: 6.0\n')
    return root


def _bomb(levels: int) -> str:
    lines = ['l0: &l0 [x, x, x, x, x, x, x, x, x]']
    lines += [f'l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']' for i in range(1, levels)]
    return '\n'.join(lines) + '\n'


BAD_INCLUDES = ['../bad/fifo.yaml', '../bad/dir.yaml', '../bad/zero.yaml', '../bad/huge.yaml', '../bad/binary.yaml',
                '../bad/list.yaml', '../bad/empty.yaml', '../bad/bomb.yaml', '../bad/dup.yaml', '../bad/missing.yaml',
                '/dev/zero', '/dev/null', '/etc/passwd', '/proc/self/status', '../../../../../etc/passwd', '..', '',
                '../graphs/ring_4.yaml', '../gains/table1.yaml', '../robots/epuck.yaml', 'x\0y', '\udcff']
ODD_VALUES = [None, True, False, 0, -1, 1, 2**31, 10**30, -(10**30), 1e-300, 1e300, -1e300, 1e-9, math.nan, math.inf,
              -math.inf, '', 'text', 'x' * 5000, '1e5', [], {}, [1, 2], [[1, 2]] * 3, {'a': 1}, [[[[[[1]]]]]],
              'two_predecessor', 'px', 'm', 'free', 'nid', 0.5, 640, 480, 3000, 1e9, -0.0]
SECTIONS = {'arena': ('width', 'height', 'enforce_bounds'),
            'control': ('dt', 'update_step', 'iocs', 'strategy', 'reference', 'dead_zone', 'nid_offset',
                        'nid_max_speed', 'estimate_init', 'saturate_commands'),
            'initial': ('seed', 'x_range', 'y_range', 'leader_heading', 'poses'),
            'run': ('mode', 'max_ticks', 'convergence_box', 'wall_timeout', 'command_timeout', 'sim_saturation',
                    'sim_collisions')}
TOP_KEYS = ('name', 'description', 'units', 'metres_per_pixel', 'arena', 'agents', 'graph', 'desired_heading',
            'phases', 'gains', 'control', 'robot', 'initial', 'run')

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**12), 10**12),
                    st.sampled_from([0, 1, -1, 1e-9, 1e9, 1e300, 640.0, 480.0, 0.02, 6.0]))
values = st.one_of(st.sampled_from(ODD_VALUES), numbers, st.text(max_size=40), st.lists(numbers, max_size=4),
                   st.sampled_from(BAD_INCLUDES))


# --- Structural mutations: on the parsed mapping, written back as YAML ---------------------------

def _set_value(data, raw):
    key = data.draw(st.sampled_from(TOP_KEYS + tuple(f'{s}.{k}' for s, keys in SECTIONS.items() for k in keys)))
    value = data.draw(values)
    section, _, leaf = key.rpartition('.')
    node = raw.setdefault(section, {}) if section else raw
    if isinstance(node, dict):
        node[leaf] = value
    return raw


def _delete_key(data, raw):
    keys = [(None, k) for k in raw] + [(s, k) for s in SECTIONS if isinstance(raw.get(s), dict) for k in raw[s]]
    if keys:
        section, key = data.draw(st.sampled_from(keys))
        (raw if section is None else raw[section]).pop(key, None)
    return raw


def _change_desired(data, raw):
    phases = raw.get('phases')
    if isinstance(phases, list) and phases and isinstance(phases[0], dict):
        phase = data.draw(st.sampled_from(phases))
        choice = data.draw(st.integers(0, 4))
        if choice == 0:
            phase['desired'] = data.draw(st.lists(st.lists(numbers, min_size=2, max_size=2), max_size=8))
        elif choice == 1:
            agents = raw.get('agents') if isinstance(raw.get('agents'), int) else 4
            phase['desired'] = [[320, 240] for _ in range(max(0, min(agents, 120)))]  # all on one point
        elif choice == 2:
            phase['start_tick'] = data.draw(st.one_of(st.integers(-10, 10**9), st.sampled_from(ODD_VALUES)))
        elif choice == 3:
            phases.append({'start_tick': data.draw(st.integers(0, 10**8)), 'desired': phase.get('desired')})
        else:
            phase.pop(data.draw(st.sampled_from(['desired', 'start_tick'])), None)
    return raw


def _change_agents(data, raw):
    raw['agents'] = data.draw(st.one_of(st.integers(-2, 12), st.sampled_from([100, 101, 10**6, 10**9, 10**100])))
    return raw


def _inline_include(data, raw):
    key = data.draw(st.sampled_from(['gains', 'robot', 'graph']))
    raw[key] = data.draw(st.one_of(st.sampled_from(BAD_INCLUDES), st.just({'edges': [[1, 0], [2, 1], [3, 2]]}),
                                   st.dictionaries(st.sampled_from(['k_theta', 'k_p', 'axle_length', 'edges', 'zz']),
                                                   values, max_size=5)))
    return raw


def _scale_number(data, raw):
    """Scale one number of a section: mostly near the plausibility bounds, so that many examples load."""
    leaves = [(s, k) for s in SECTIONS if isinstance(raw.get(s), dict) for k, v in raw[s].items()
              if isinstance(v, (int, float)) and not isinstance(v, bool)]
    leaves += [(None, k) for k in ('metres_per_pixel', 'desired_heading') if isinstance(raw.get(k), (int, float))]
    if leaves:
        section, key = data.draw(st.sampled_from(leaves))
        node = raw if section is None else raw[section]
        factor = data.draw(st.sampled_from([0, 0.5, 0.9, 1.1, 2, 5, 8, 10, 100, 1e4, -1]))
        node[key] = type(node[key])(node[key] * factor) if isinstance(node[key], int) else node[key] * factor
    return raw


STRUCTURAL = [_set_value, _delete_key, _change_desired, _change_agents, _inline_include, _scale_number,
              _scale_number]


# --- Textual mutations: on the bytes -------------------------------------------------------------

def _lines(text):
    return text.split(b'\n')


def _duplicate_line(data, text):
    lines = _lines(text)
    i = data.draw(st.integers(0, len(lines) - 1))
    j = data.draw(st.integers(0, len(lines)))
    lines.insert(j, lines[i])
    return b'\n'.join(lines)


def _delete_line(data, text):
    lines = _lines(text)
    del lines[data.draw(st.integers(0, len(lines) - 1))]
    return b'\n'.join(lines)


def _truncate(data, text):
    return text[: data.draw(st.integers(0, len(text)))]


SNIPPETS = [b'\xff', b'\x00', b'\t', b'\r', b'\xc3', b'\xef\xbb\xbf', b'&a ', b'*a', b'!!', b'? ', b'<<: ', b': ',
            b'- ', b'---\n', b'...\n', b'%YAML 1.1\n', b'"', b"'", b'#', b'{', b'[', b'!!python/object:os.system ']


def _insert_bytes(data, text):
    at = data.draw(st.integers(0, len(text)))
    blob = data.draw(st.one_of(st.binary(max_size=30), st.sampled_from(SNIPPETS)))
    return text[:at] + blob + text[at:]


def _insert_text(data, text):
    at = data.draw(st.integers(0, len(text)))
    return text[:at] + data.draw(st.text(max_size=30)).encode('utf-8', 'surrogatepass') + text[at:]


def _deep_nesting(data, text):
    depth = data.draw(st.sampled_from([31, 32, 33, 100, 5000, 100_000]))
    kind = data.draw(st.sampled_from(['[', '{', '- ', 'block']))
    key = data.draw(st.sampled_from([b'description', b'phases', b'gains', b'agents', b'control']))
    if kind == 'block':
        depth = min(depth, 1200)  # indentation grows quadratically with depth
        nested = b'\n' + b''.join(b' ' * (i + 1) + b'k:\n' for i in range(depth)) + b' ' * (depth + 1) + b'1'
    else:
        nested = kind.encode() * depth + b'1'
    return re.sub(rb'^' + key + rb':.*$', key + b': ' + nested, text, count=1, flags=re.M)


def _alias_bomb(data, text):
    levels = data.draw(st.integers(2, 9))
    key = data.draw(st.sampled_from([b'description', b'phases', b'gains', b'agents', b'name', b'initial']))
    bomb = _bomb(levels).encode()
    body = re.sub(rb'^' + key + rb':.*$', key + f': *l{levels - 1}'.encode(), text, count=1, flags=re.M)
    return bomb + body if data.draw(st.booleans()) else body + b'\n' + bomb  # after its use: an undefined alias


def _recursive_alias(data, text):
    return text + data.draw(st.sampled_from([b'\nx: &r [*r]\n', b'\ndescription: &r {a: *r}\n', b'\nrun: &r [*r]\n']))


def _many_aliases(data, text):
    count = data.draw(st.sampled_from([99, 100, 101, 5000]))
    return b'anchor: &a 1\n' + text + b'\nmany: [' + b', '.join([b'*a'] * count) + b']\n'


def _bad_include(data, text):
    key = data.draw(st.sampled_from([b'gains', b'robot', b'graph']))
    target = data.draw(st.sampled_from(BAD_INCLUDES)).encode('utf-8', 'surrogateescape')
    quoted = b'"' + target.replace(b'\0', b'\\0') + b'"'
    return re.sub(rb'^' + key + rb':.*$', key + b': ' + quoted, text, count=1, flags=re.M)


def _huge_value(data, text):
    size = data.draw(st.sampled_from([10_000, 100_000, 140_000, 2_000_000]))
    key = data.draw(st.sampled_from([b'name', b'description', b'agents', b'units']))
    return re.sub(rb'^' + key + rb':.*$', key + b': ' + b'x' * size, text, count=1, flags=re.M)


def _random_file(data, text):
    return data.draw(st.binary(max_size=3000))


def _crlf_or_tabs(data, text):
    return text.replace(b'\n', b'\r\n') if data.draw(st.booleans()) else text.replace(b'  ', b'\t', 1)


TEXTUAL = [_duplicate_line, _delete_line, _truncate, _insert_bytes, _insert_text, _deep_nesting, _alias_bomb,
           _recursive_alias, _many_aliases, _bad_include, _huge_value, _random_file, _crlf_or_tabs]


def _generate(data) -> bytes:
    name = data.draw(st.sampled_from(sorted(BASE_TEXT)))
    text = BASE_TEXT[name]
    if data.draw(st.booleans()):
        raw = copy.deepcopy(BASE_RAW[name])
        for mutate in data.draw(st.lists(st.sampled_from(STRUCTURAL), min_size=1, max_size=3)):
            raw = mutate(data, raw)
        text = yaml.safe_dump(raw, sort_keys=False, allow_unicode=True).encode('utf-8', 'surrogateescape')
    for mutate in data.draw(st.lists(st.sampled_from(TEXTUAL), min_size=0, max_size=2)):
        text = mutate(data, text)
    return text


# --- The properties ------------------------------------------------------------------------------

def assert_plausible(sc: Scenario) -> None:
    """The documented bounds of a loaded scenario (docs/scenarios.md), restated independently."""
    w, h = sc.arena.width, sc.arena.height
    assert 0 < w <= 1000 and 0 < h <= 1000
    assert 1 <= sc.num_agents <= 100
    assert re.fullmatch(r'\w[\w.+-]{0,79}', sc.name)
    gap = 2 * sc.body_radius if sc.body_radius > 0 else 1e-6
    for phase in sc.formation.phases:
        d = np.asarray(phase.desired)
        assert np.all(np.isfinite(d))
        assert np.all(d >= -1e-9) and np.all(d[:, 0] <= w + 1e-9) and np.all(d[:, 1] <= h + 1e-9)
        dist = np.linalg.norm(d[:, None] - d[None], axis=-1)[np.triu_indices(sc.num_agents, 1)]
        assert np.all(dist >= gap)
        if sc.run.mode == 'free':
            assert phase.start_tick * sc.control.dt < sc.run.wall_timeout
    dt = sc.control.dt
    assert 1e-3 <= dt <= 1.0
    total = sc.formation.phases[-1].start_tick + sc.run.max_ticks
    assert total <= 10_000_000 and total * dt < 2**31 and total < 2**32
    assert 0 < sc.run.convergence_box <= 0.1 * min(w, h)
    assert 0 <= sc.control.dead_zone < sc.run.convergence_box
    assert -1e-9 <= sc.initial.x_range[0] <= sc.initial.x_range[1] <= w + 1e-9
    assert -1e-9 <= sc.initial.y_range[0] <= sc.initial.y_range[1] <= h + 1e-9
    for angle in (sc.formation.desired_heading, sc.initial.leader_heading):
        assert abs(angle) <= 2 * math.pi
    if sc.initial.poses is not None:
        assert np.all(np.isfinite(sc.initial.poses)) and np.all(np.abs(sc.initial.poses[:, 2]) <= 2 * math.pi)
    if sc.run.mode == 'free':
        assert sc.run.command_timeout >= 2 * dt
    c = sc.control
    for value in (*vars(c.gains).values(), sc.robot.axle_length, sc.robot.max_wheel_speed, sc.run.wall_timeout,
                  sc.run.command_timeout, sc.metres_per_pixel, c.nid_offset, c.nid_max_speed or 1.0):
        assert math.isfinite(value) and value > 0
    for value in (c.update_step, c.dead_zone, sc.body_radius):
        assert math.isfinite(value) and value >= 0
    # The self-contained copy (recorded in bags) reads back the same.
    again = scenario_from_yaml(resolved_yaml(sc), source='copy')
    assert again.control == sc.control and again.run == sc.run and again.formation.edges == sc.formation.edges


def check_one(path: Path) -> str:
    """Load ``path``; the outcome must be a clear refusal or a plausible scenario."""
    start = time.process_time()
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        message = str(exc)
        outcome = 'refused'
        assert message.startswith(f'{path}: '), message
        assert '\n' not in message and '\r' not in message, message
        assert len(message.replace(str(path), '')) < 300, message
    else:
        outcome = 'loaded'
        assert_plausible(sc)
    cpu = time.process_time() - start
    STATS[outcome] += 1
    STATS['cpu_max'] = max(STATS['cpu_max'], cpu)
    STATS['cpu_total'] += cpu
    assert cpu < CPU_LIMIT, f'{cpu:.2f} s of CPU for one scenario'
    return outcome


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_malformed_scenarios_are_refused_clearly_or_load_plausibly(tree, data):
    path = tree / 'scenarios' / 'fuzz.yaml'
    path.write_bytes(_generate(data))
    check_one(path)


def test_fuzz_statistics():
    # Runs after the fuzz test (file order): it saw both outcomes, so the generator is not trivial.
    if STATS['refused'] + STATS['loaded'] == 0:
        pytest.skip('the fuzz test did not run in this session')
    print(f"\nfuzz: {STATS['refused']} refused, {STATS['loaded']} loaded, CPU per example "
          f"mean {STATS['cpu_total'] / (STATS['refused'] + STATS['loaded']) * 1e3:.1f} ms, "
          f"max {STATS['cpu_max'] * 1e3:.1f} ms")
    assert STATS['refused'] + STATS['loaded'] >= EXAMPLES
    assert STATS['refused'] > 0 and STATS['loaded'] > 0


# --- The worst cases through the command line ----------------------------------------------------

def _worst_cases(tree: Path) -> dict[str, bytes]:
    base = BASE_TEXT['paper_static.yaml']
    return {
        'deep': b'name: ' + b'[' * 100_000 + b'\n',
        'bomb': _bomb(9).encode() + base.replace(b'description: Paper', b'description: *l8\nl9: Paper'),
        'zero': base.replace(b'gains: ../gains/table1.yaml', b'gains: /dev/zero'),
        'fifo': base.replace(b'gains: ../gains/table1.yaml', b'gains: ../bad/fifo.yaml'),
        'nonutf8': base.replace(b'name: paper', b'name: pa\xff\xfeper'),
        'big': base.replace(b'name: paper_static', b'name: ' + b'x' * 2_000_000),
    }


def test_the_worst_cases_exit_2_with_one_line_naming_the_file(tree):
    paths = {}
    for name, text in _worst_cases(tree).items():
        paths[name] = tree / 'scenarios' / f'{name}.yaml'
        paths[name].write_bytes(text)
    procs = {name: subprocess.Popen([sys.executable, '-m', 'iocs_bringup.cli', 'check', str(path)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, path in paths.items()}
    try:
        for name, proc in procs.items():
            out, err = proc.communicate(timeout=240)  # a hang guard, not a speed bound
            lines = err.splitlines()
            assert proc.returncode == 2, (name, err[-2000:])
            assert len(lines) == 1 and len(err) < 400, (name, err[:2000])
            assert lines[0].startswith(f'iocs: invalid scenario: {paths[name]}: '), (name, lines[0])
            assert out == ''
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
