"""Scenario files: loading, validation and conversion to SI units.

A scenario YAML describes one experiment: the agents, graph, goal phases, gains, control variant,
initial conditions and how to run it. Lengths in the file are in ``units`` (``px`` for the paper's
640x480 camera plane, or ``m``) and are converted to metres here, once, with ``metres_per_pixel``.
Everything the rest of the system sees is SI. Any problem raises :class:`ScenarioError` naming the
file and the field, before anything starts: one line, ``<file>: <field or line>: <what>``, with any
value it quotes cut short.

Every text goes through one bounded YAML loader (:mod:`iocs_agent.yamlsafe`): the file, the files
it includes (``gains``, ``robot``, ``graph`` may name a YAML file), ``--set`` values and recorded
copies. Besides types and counts, values the rest of the system would mishandle are refused
(plausibility, see the limits below and docs/scenarios.md).
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from iocs_agent.formation import GRAPHS, Formation, Phase, named_graph
from iocs_agent.kinematics import WheelLimits
from iocs_agent.law import ControlParams, EstimateInit, Gains, Reference, Strategy
from iocs_agent.safety import SafetyKind, SafetyParams, WallMode
from iocs_agent.units import px_to_m
from iocs_agent.yamlsafe import MAX_BYTES, YamlError, dump, load, one_line, read_regular_file, short

FloatArray = NDArray[np.float64]

MODES = ('lockstep', 'free')

# Plausibility limits (docs/scenarios.md gives the reasons).
MAX_AGENTS = 100  # one process per agent in `iocs run`; Formation's graph check is O(N * edges)
MAX_RUN_TICKS = 10_000_000  # last phase start + max_ticks: 55 h at 50 Hz; ticks are uint32 in messages
DT_RANGE = (1e-3, 1.0)  # s: 1 kHz to 1 Hz; with MAX_RUN_TICKS a run's stamps stay below 1e7 s (int32 s)
MAX_ARENA_SIDE = 1000.0  # m
BOX_FRACTION = 0.1  # run.convergence_box at most this fraction of the arena's shorter side
MAX_ANGLE = 2.0 * math.pi  # rad: a larger heading is most likely in degrees
POINT_SEPARATION = 1e-6  # m: desired positions of point robots closer than this coincide
ARENA_TOLERANCE = 1e-9  # m: rounding of the px -> m conversion at the arena's border
NAME_PATTERN = re.compile(r'\w[\w.+-]{0,79}')  # the name becomes part of a run directory's name
_KEY_PATTERN = re.compile(r'[\w.+-]{1,40}')


class ScenarioError(ValueError):
    """A scenario file or value that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Arena:
    """The field the camera sees: ``[0, width] x [0, height]`` [m]."""

    width: float
    height: float
    enforce_bounds: bool = False


_WHOLE_DRAWS = 10_000  # tries of a whole separated draw, then of one robot's position


@dataclass(frozen=True)
class InitialConditions:
    """How the first poses are chosen: explicit ``poses`` (N, 3), else a seeded uniform draw."""

    seed: int
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    leader_heading: float
    poses: FloatArray | None = None

    def _separated(self, poses: FloatArray, min_separation: float, rng: np.random.Generator) -> FloatArray:
        """``poses`` with every robot that is too close to one before it redrawn in the ranges (in order)."""
        out = np.array(poses, dtype=float)
        for i in range(1, len(out)):
            for _attempt in range(_WHOLE_DRAWS):
                if np.all(np.hypot(*(out[:i, :2] - out[i, :2]).T) >= min_separation):
                    break
                out[i, 0] = rng.uniform(*self.x_range)
                out[i, 1] = rng.uniform(*self.y_range)
            else:
                raise ScenarioError(f'cannot place {len(out)} robots {min_separation} m apart in the ranges')
        return out

    def _whole_draw_chance(self, num_agents: int, min_separation: float) -> float:
        """About how often a whole uniform draw keeps every robot ``min_separation`` [m] from the others
        (each robot must miss the discs of the ones before it; edges ignored, so it errs high)."""
        area = (self.x_range[1] - self.x_range[0]) * (self.y_range[1] - self.y_range[0])
        if area <= 0:
            return 1.0
        disc = math.pi * min_separation ** 2 / area
        return float(np.prod(np.clip(1.0 - disc * np.arange(num_agents), 0.0, 1.0)))

    def draw(self, num_agents: int, rounds: int | None = None, seed: int | None = None,
             min_separation: float = 0.0) -> FloatArray:
        """Initial poses (N, 3), or (rounds, N, 3) when ``rounds`` is given; world frame, m and rad.

        Positions are uniform in the ranges, headings uniform in [-pi, pi), the leader's heading is
        ``leader_heading``. Explicit ``poses`` are returned as they are (repeated over rounds).
        ``min_separation`` [m] > 0 redraws until no two robots are closer (the paper's point robots
        may overlap; real ones and their camera markers may not); when no whole draw succeeds (many
        robots) the robots too close are redrawn one by one (at once, when a whole draw is hopeless).
        The default keeps the paper's draw.
        """
        if min_separation > 0 and self.poses is None:
            rng = np.random.default_rng(self.seed if seed is None else seed)
            out = []
            hopeless = self._whole_draw_chance(num_agents, min_separation) * _WHOLE_DRAWS < 0.1
            whole_draws = 1 if hopeless else _WHOLE_DRAWS
            for _ in range(1 if rounds is None else rounds):
                for _attempt in range(whole_draws):
                    candidate = self.draw(num_agents, seed=int(rng.integers(2**31)))
                    gaps = np.linalg.norm(candidate[:, None, :2] - candidate[None, :, :2], axis=-1)
                    if np.all(gaps[np.triu_indices(num_agents, 1)] >= min_separation):
                        out.append(candidate)
                        break
                else:  # many robots: a whole draw is almost never apart; move the ones too close instead
                    out.append(self._separated(candidate, min_separation, rng))
            return out[0] if rounds is None else np.array(out)
        if self.poses is not None:
            poses = np.array(self.poses, dtype=float)
            return poses if rounds is None else np.repeat(poses[None], rounds, axis=0)
        rng = np.random.default_rng(self.seed if seed is None else seed)
        shape = (1 if rounds is None else rounds, num_agents)
        poses = np.empty(shape + (3,))
        poses[..., 0] = rng.uniform(*self.x_range, size=shape)
        poses[..., 1] = rng.uniform(*self.y_range, size=shape)
        poses[..., 2] = rng.uniform(-math.pi, math.pi, size=shape)
        poses[..., 0, 2] = self.leader_heading
        return poses[0] if rounds is None else poses


@dataclass(frozen=True)
class RunSettings:
    """How a run is executed and when it stops.

    Attributes:
        mode: ``lockstep`` (tick k+1 only after every command of tick k, sim time) or ``free``
            (wall clock at 1/dt, as with hardware).
        max_ticks: stop without convergence after this many ticks of the last phase.
        convergence_box: half width of the per-axis box around each desired position [m].
        wall_timeout: stop after this much wall time [s].
        command_timeout: free-running: a robot keeps its last command at most this long [s].
        sim_saturation: the simulated robots saturate their wheels (``robot`` limits).
        sim_collisions: the simulated robots are discs of ``robot.body_radius`` that push each
            other apart instead of passing through (the paper's robots are points), and start
            at least a body diameter apart.
    """

    mode: str = 'lockstep'
    max_ticks: int = 3000
    convergence_box: float = 0.015
    wall_timeout: float = 600.0
    command_timeout: float = 0.25
    sim_saturation: bool = False
    sim_collisions: bool = False


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, all in SI units.

    ``body_radius`` [m] is the robot's footprint (``robot.body_radius``, 0 for point robots): the
    simulator's collisions and the size of the camera markers (a marker covers the robot's top).
    ``safety`` is the safety stage every agent applies after its law (``control.safety`` and the
    ``safety:`` section; its ``body_radius`` is the robot's).
    ``raw`` is the validated mapping as written, with included files inlined.
    """

    name: str
    description: str
    metres_per_pixel: float
    arena: Arena
    formation: Formation
    control: ControlParams
    robot: WheelLimits
    initial: InitialConditions
    run: RunSettings
    body_radius: float = 0.0
    safety: SafetyParams = field(default_factory=SafetyParams)
    source: Path | None = None
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def num_agents(self) -> int:
        return self.formation.num_agents


# Allowed keys of each section, with whether they are required.
_SCHEMA: dict[str, dict[str, bool]] = {
    '': {
        'name': True, 'description': False, 'units': True, 'metres_per_pixel': False, 'arena': True,
        'agents': True, 'graph': True, 'desired_heading': False, 'phases': True, 'gains': True,
        'control': False, 'robot': True, 'initial': True, 'run': False, 'safety': False,
    },
    'safety': {'margin': False, 'wall_margin': False, 'sensing_radius': False, 'gain': False,
               'projection_distance': False, 'walls': False, 'right_hand_bias': False, 'obstacle_radius': False,
               'escape_after': False, 'escape_for': False, 'escape_speed': False},
    'arena': {'width': True, 'height': True, 'enforce_bounds': False},
    'gains': {'k_theta': True, 'k_p_hat': True, 'k_p': True, 'k_v': True, 'k_omega': True},
    'control': {
        'dt': False, 'update_step': False, 'iocs': False, 'strategy': False, 'reference': False,
        'dead_zone': False, 'nid_offset': False, 'nid_max_speed': False, 'estimate_init': False,
        'saturate_commands': False, 'safety': False,
    },
    'robot': {'name': False, 'axle_length': True, 'max_wheel_speed': True, 'wheel_diameter': False,
              'steps_per_revolution': False, 'max_steps_per_second': False, 'body_radius': False},
    'initial': {'seed': False, 'x_range': False, 'y_range': False, 'leader_heading': False, 'poses': False},
    'run': {'mode': False, 'max_ticks': False, 'convergence_box': False, 'wall_timeout': False,
            'command_timeout': False, 'sim_saturation': False, 'sim_collisions': False},
    'graph': {'edges': True},
    'phase': {'start_tick': True, 'desired': True},
}


# The repository's own config/ (this file is src/iocs_agent/iocs_agent/scenario.py): always includable.
SHIPPED_CONFIG = Path(__file__).resolve().parents[3] / 'config'


def _error(source: str, where: str, what: str) -> ScenarioError:
    return ScenarioError(f'{one_line(source, 1000)}: {one_line(where or "(top level)", 100)}: {one_line(what, 200)}')


class _Reader:
    """Reads typed values out of the raw mapping, naming the file and field on error."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, message: str) -> ScenarioError:
        return _error(self.source, where, message)

    def section(self, data: Any, where: str, schema: str) -> dict[str, Any]:
        if not isinstance(data, Mapping):
            raise self.fail(where, f'must be a mapping, got {_kind(data)}')
        allowed = _SCHEMA[schema]
        for key in data:
            if key not in allowed:
                # Only a key that looks like a name is quoted: a line of some other file read as a
                # key (``/etc/shadow`` lines end in ':') is not.
                named = isinstance(key, str) and _KEY_PATTERN.fullmatch(key)
                raise self.fail(_join(where, key) if named else where,
                                f'{"unknown key" if named else "a key that is not a name"} '
                                f'(allowed: {", ".join(sorted(allowed))})')
        for key, required in allowed.items():
            if required and key not in data:
                raise self.fail(_join(where, key), 'missing')
        return dict(data)

    def number(self, value: Any, where: str, positive: bool = False, non_negative: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f'must be a number, got {short(value)}')
        try:
            number = float(value)
        except OverflowError:  # an integer beyond the float range
            number = math.inf
        if not math.isfinite(number):
            raise self.fail(where, f'must be finite, got {short(value)}')
        if positive and number <= 0:
            raise self.fail(where, f'must be positive, got {short(value)}')
        if non_negative and number < 0:
            raise self.fail(where, f'must not be negative, got {short(value)}')
        return number

    def angle(self, value: Any, where: str) -> float:
        angle = self.number(value, where)
        if abs(angle) > MAX_ANGLE:
            raise self.fail(where, f'{angle:g} rad is more than 2 pi (an angle in degrees? angles are in radians)')
        return angle

    def integer(self, value: Any, where: str, minimum: int = 0, maximum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(where, f'must be an integer, got {short(value)}')
        if value < minimum:
            raise self.fail(where, f'must be at least {minimum}, got {short(value)}')
        if maximum is not None and value > maximum:
            raise self.fail(where, f'must be at most {maximum}, got {short(value)}')
        return int(value)

    def boolean(self, value: Any, where: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(where, f'must be true or false, got {short(value)}')
        return value

    def text(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise self.fail(where, f'must be a string, got {short(value)}')
        return value

    def choice(self, value: Any, where: str, choices: Sequence[str]) -> str:
        if not isinstance(value, str) or value not in choices:
            raise self.fail(where, f'must be one of {", ".join(choices)}, got {short(value)}')
        return str(value)

    def matrix(self, value: Any, where: str, rows: int | None, cols: int) -> FloatArray:
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise self.fail(where, f'must be a list, got {_kind(value)}')
        if rows is not None and len(value) != rows:
            raise self.fail(where, f'must have {rows} entries (one per agent), got {len(value)}')
        out = np.empty((len(value), cols))
        for r, row in enumerate(value):
            if not isinstance(row, Sequence) or isinstance(row, str) or len(row) != cols:
                raise self.fail(f'{where}[{r}]', f'must be a list of {cols} numbers, got {short(row)}')
            for c, item in enumerate(row):
                out[r, c] = self.number(item, f'{where}[{r}][{c}]')
        return out

    def pair(self, value: Any, where: str) -> tuple[float, float]:
        m = self.matrix([value], where, 1, 2)[0]
        if m[0] > m[1]:
            raise self.fail(where, f'lower bound {m[0]:g} above upper bound {m[1]:g}')
        return float(m[0]), float(m[1])


def _join(where: str, key: str) -> str:
    return f'{where}.{key}' if where else key


def _kind(value: Any) -> str:
    """What a YAML value is, for messages that must not show it."""
    if value is None:
        return 'nothing (null)'
    names = {bool: 'true/false', int: 'an integer', float: 'a number', str: 'a string', list: 'a list',
             dict: 'a mapping'}
    return names.get(type(value), type(value).__name__)


@dataclass(frozen=True)
class _Includes:
    """Where included files resolve (``base``, ``None``: no includes) and the trees they must be in."""

    base: Path | None
    roots: tuple[Path, ...] = ()


def config_tree(scenario_dir: str | Path) -> Path:
    """The tree a scenario's includes must stay in by default: the parent of the scenario's directory.

    For ``config/scenarios/paper_static.yaml`` that is ``config/`` (``../gains/table1.yaml``,
    ``../robots/epuck.yaml``, ``../graphs/*.yaml``), and the same for a user's own tree laid out
    the same way. A scenario in a top-level directory (``/tmp/s.yaml``) gets that directory, never ``/``.
    """
    directory = Path(scenario_dir).resolve()
    return directory.parent if directory.parent.parent != directory.parent else directory


def _includes_for(base: Path | None, include_root: str | Path | None) -> _Includes:
    if base is None:
        return _Includes(None)
    root = config_tree(base) if include_root is None else Path(include_root).resolve()
    return _Includes(Path(base), (root, SHIPPED_CONFIG))


def _include(value: Any, includes: _Includes, reader: _Reader, where: str) -> Any:
    """A string value names a YAML file holding a mapping; the mapping replaces it.

    The file is resolved relative to the including file's directory and must be a regular file in
    one of ``includes.roots``. Nothing of the file's content is quoted when it is not a valid YAML
    mapping.
    """
    if not isinstance(value, str):
        return value
    if includes.base is None:
        raise reader.fail(where, f'names a file ({short(value)}), but this scenario must be self-contained')
    path = Path(value)
    if not path.is_absolute():
        path = includes.base / path
    shown = one_line(str(path), 120)
    try:
        real = path.resolve()
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a NUL byte, a lone surrogate
        raise reader.fail(where, f'cannot resolve included file {shown}') from None
    if not any(real.is_relative_to(root) for root in includes.roots):
        tree = one_line(str(includes.roots[0]), 80)
        raise reader.fail(where, f'included file {shown} is outside the config tree {tree} '
                                 '(load_scenario(include_root=...) allows another tree)')
    try:
        content = load(read_regular_file(real))
    except YamlError as exc:
        # Quoted parts of PyYAML's messages (aliases, tags, keys) are the file's content.
        what = re.sub(r"'[^']*'|\"[^\"]*\"", '…', exc.what)
        raise reader.fail(where, f'included file {shown}: {exc.where + ": " if exc.where else ""}{what}') from None
    if not isinstance(content, dict):
        raise reader.fail(where, f'included file {shown} must hold a mapping, got {_kind(content)}')
    return content


def parse_scenario(raw: Any, source: str = '<scenario>', base: Path | None = None,
                   include_root: str | Path | None = None) -> Scenario:
    """Validate a scenario mapping (as loaded from YAML) and convert it to SI.

    Args:
        raw: the loaded YAML document.
        source: name of the file, used in error messages.
        base: directory against which included files (``gains``, ``graph``, ``robot``) resolve;
            ``None``: the scenario must be self-contained (no includes).
        include_root: the tree included files must be in (besides the repository's ``config/``);
            default :func:`config_tree` of ``base``. ``'/'`` allows any file.

    Raises:
        ScenarioError: on any unknown key, missing field, wrong type, non-finite number, bad graph,
            count mismatch, bad include or implausible value (docs/scenarios.md).
    """
    rd = _Reader(source)
    includes = _includes_for(base, include_root)
    top = rd.section(raw, '', '')
    name = rd.text(top['name'], 'name')
    if not NAME_PATTERN.fullmatch(name):
        raise rd.fail('name', f'must be 1 to 80 letters, digits, _ . + - (it names the run directory), '
                              f'got {short(name)}')
    units = rd.choice(top['units'], 'units', ('px', 'm'))
    if units == 'px':
        if 'metres_per_pixel' not in top:
            raise rd.fail('metres_per_pixel', 'missing (required when units is px)')
        scale = rd.number(top['metres_per_pixel'], 'metres_per_pixel', positive=True)
    else:
        scale = rd.number(top.get('metres_per_pixel', 1.0), 'metres_per_pixel', positive=True)
    length_scale = scale if units == 'px' else 1.0

    def metres(value: Any, where: str, positive: bool = False) -> FloatArray:
        with np.errstate(over='ignore', under='ignore'):
            out = px_to_m(value, length_scale)
        if not np.all(np.isfinite(out)):
            raise rd.fail(where, f'too large once converted to metres (metres_per_pixel {scale:g})')
        if positive and np.any(out <= 0):
            raise rd.fail(where, f'too small once converted to metres (metres_per_pixel {scale:g})')
        return out

    def length(value: Any, where: str, positive: bool = False, non_negative: bool = False) -> float:
        number = rd.number(value, where, positive=positive, non_negative=non_negative)
        return float(metres(number, where, positive=positive))

    def shown(metres: float) -> str:
        return f'{metres / length_scale:.6g} {units}'

    n = rd.integer(top['agents'], 'agents', minimum=1, maximum=MAX_AGENTS)

    arena_raw = rd.section(top['arena'], 'arena', 'arena')
    arena = Arena(
        width=length(arena_raw['width'], 'arena.width', positive=True),
        height=length(arena_raw['height'], 'arena.height', positive=True),
        enforce_bounds=rd.boolean(arena_raw.get('enforce_bounds', False), 'arena.enforce_bounds'),
    )
    for side in ('width', 'height'):
        if getattr(arena, side) > MAX_ARENA_SIDE:
            raise rd.fail(f'arena.{side}', f'{shown(getattr(arena, side))} is larger than {MAX_ARENA_SIDE:g} m')

    inlined = dict(top)  # the mapping with included files in place, kept as Scenario.raw
    named = top['graph'] if isinstance(top['graph'], str) and top['graph'] in GRAPHS else None
    edges: tuple[tuple[int, int], ...] = ()
    if named is not None:
        pass  # generated from the first phase's desired positions, below
    elif isinstance(top['graph'], str) and not top['graph'].endswith(('.yaml', '.yml')):
        raise rd.fail('graph', f'unknown graph {short(top["graph"])}: one of {", ".join(GRAPHS)}, {{edges: [...]}} '
                               'or an included .yaml file')
    else:
        inlined['graph'] = _include(top['graph'], includes, rd, 'graph')
        graph = rd.section(inlined['graph'], 'graph', 'graph')
        edge_list = rd.matrix(graph['edges'], 'graph.edges', None, 2)
        if not np.all(edge_list == np.round(edge_list)):
            raise rd.fail('graph.edges', 'agent indices must be integers')
        edges = tuple((int(i), int(j)) for i, j in edge_list)

    phases_raw = top['phases']
    if not isinstance(phases_raw, Sequence) or isinstance(phases_raw, str) or not phases_raw:
        raise rd.fail('phases', 'must be a non-empty list')
    phases = []
    for k, item in enumerate(phases_raw):
        where = f'phases[{k}]'
        ph = rd.section(item, where, 'phase')
        desired = rd.matrix(ph['desired'], f'{where}.desired', n, 2)
        start = rd.integer(ph['start_tick'], f'{where}.start_tick', maximum=MAX_RUN_TICKS)
        phases.append(Phase(start, metres(desired, f'{where}.desired')))
    if named is not None:
        try:
            edges = tuple(named_graph(named, phases[0].desired))
        except ValueError as exc:
            raise rd.fail('graph', str(exc)) from None

    try:
        formation = Formation(
            num_agents=n,
            edges=edges,
            phases=tuple(phases),
            desired_heading=rd.angle(top.get('desired_heading', 0.0), 'desired_heading'),
        )
    except ValueError as exc:
        field_name = 'phases' if 'phase' in str(exc) else 'graph'
        raise rd.fail(field_name, str(exc)) from None

    inlined['gains'] = _include(top['gains'], includes, rd, 'gains')
    gains_raw = rd.section(inlined['gains'], 'gains', 'gains')
    gains = Gains(**{k: rd.number(v, f'gains.{k}', positive=True) for k, v in gains_raw.items()})

    inlined['robot'] = _include(top['robot'], includes, rd, 'robot')
    robot_raw = rd.section(inlined['robot'], 'robot', 'robot')
    robot = WheelLimits(
        axle_length=rd.number(robot_raw['axle_length'], 'robot.axle_length', positive=True),
        max_wheel_speed=rd.number(robot_raw['max_wheel_speed'], 'robot.max_wheel_speed', positive=True),
    )
    if 'name' in robot_raw:
        rd.text(robot_raw['name'], 'robot.name')
    for key in ('wheel_diameter', 'steps_per_revolution', 'max_steps_per_second'):  # recorded, not used here
        if key in robot_raw:
            rd.number(robot_raw[key], f'robot.{key}', positive=True)

    ctl = rd.section(top.get('control', {}), 'control', 'control')
    nid_max = ctl.get('nid_max_speed')
    dt = rd.number(ctl.get('dt', 0.02), 'control.dt', positive=True)
    if not DT_RANGE[0] <= dt <= DT_RANGE[1]:
        raise rd.fail('control.dt', f'must be between {DT_RANGE[0]:g} and {DT_RANGE[1]:g} s (a control period), '
                                    f'got {dt:g}')
    control = ControlParams(
        dt=dt,
        gains=gains,
        update_step=length(ctl.get('update_step', 1.0 if units == 'px' else 0.0025), 'control.update_step',
                           non_negative=True),
        iocs=rd.boolean(ctl.get('iocs', True), 'control.iocs'),
        strategy=Strategy(rd.choice(ctl.get('strategy', 'ncs'), 'control.strategy', [s.value for s in Strategy])),
        reference=Reference(rd.choice(ctl.get('reference', 'faithful'), 'control.reference',
                                      [r.value for r in Reference])),
        dead_zone=length(ctl.get('dead_zone', 1e-6 if units == 'px' else 2.5e-9), 'control.dead_zone',
                         non_negative=True),
        nid_offset=length(ctl.get('nid_offset', 10.0 if units == 'px' else 0.025), 'control.nid_offset',
                          positive=True),
        nid_max_speed=None if nid_max is None else rd.number(nid_max, 'control.nid_max_speed', positive=True),
        wheel_limits=robot if rd.boolean(ctl.get('saturate_commands', False), 'control.saturate_commands') else None,
        estimate_init=EstimateInit(rd.choice(ctl.get('estimate_init', 'own_position'), 'control.estimate_init',
                                             [e.value for e in EstimateInit])),
    )

    ini = rd.section(top['initial'], 'initial', 'initial')

    def span(key: str, default: tuple[float, float], side: float) -> tuple[float, float]:
        if key not in ini:
            return default
        low, high = (float(v) for v in metres(rd.pair(ini[key], f'initial.{key}'), f'initial.{key}'))
        if low < -ARENA_TOLERANCE or high > side + ARENA_TOLERANCE:
            raise rd.fail(f'initial.{key}', f'[{shown(low)}, {shown(high)}] is not inside the arena '
                                            f'[0, {shown(side)}]')
        return low, high

    x_range = span('x_range', (0.0, arena.width), arena.width)
    y_range = span('y_range', (0.0, arena.height), arena.height)
    poses = None
    if 'poses' in ini:  # may lie outside the arena: a robot can start out of the camera's view
        poses = rd.matrix(ini['poses'], 'initial.poses', n, 3)
        for i, heading in enumerate(poses[:, 2]):
            rd.angle(heading, f'initial.poses[{i}][2]')
        poses[:, :2] = metres(poses[:, :2], 'initial.poses')
    initial = InitialConditions(
        seed=rd.integer(ini.get('seed', 0), 'initial.seed'),
        x_range=x_range,
        y_range=y_range,
        leader_heading=rd.angle(ini.get('leader_heading', 0.0), 'initial.leader_heading'),
        poses=poses,
    )

    run_raw = rd.section(top.get('run', {}), 'run', 'run')
    run = RunSettings(
        mode=rd.choice(run_raw.get('mode', 'lockstep'), 'run.mode', MODES),
        max_ticks=rd.integer(run_raw.get('max_ticks', 3000), 'run.max_ticks', minimum=1, maximum=MAX_RUN_TICKS),
        convergence_box=length(run_raw.get('convergence_box', 6.0 if units == 'px' else 0.015),
                               'run.convergence_box', positive=True),
        wall_timeout=rd.number(run_raw.get('wall_timeout', 600.0), 'run.wall_timeout', positive=True),
        command_timeout=rd.number(run_raw.get('command_timeout', 0.25), 'run.command_timeout', positive=True),
        sim_saturation=rd.boolean(run_raw.get('sim_saturation', False), 'run.sim_saturation'),
        sim_collisions=rd.boolean(run_raw.get('sim_collisions', False), 'run.sim_collisions'),
    )
    body_radius = rd.number(robot_raw.get('body_radius', 0.0), 'robot.body_radius', non_negative=True)
    if run.sim_collisions and body_radius <= 0:
        raise rd.fail('run.sim_collisions', 'needs robot.body_radius > 0')
    safety = _read_safety(rd, ctl, top, inlined, includes, body_radius, length)
    scenario = Scenario(
        name=name,
        description=rd.text(top.get('description', ''), 'description'),
        metres_per_pixel=scale,
        arena=arena,
        formation=formation,
        control=control,
        robot=robot,
        initial=initial,
        run=run,
        body_radius=body_radius,
        safety=safety,
        source=Path(source) if source != '<scenario>' else None,
        raw=copy.deepcopy(inlined),
    )
    _refuse_implausible(rd, scenario, shown)
    return scenario


def _read_safety(rd: _Reader, ctl: Mapping[str, Any], top: Mapping[str, Any], inlined: dict[str, Any],
                 includes: _Includes, body_radius: float, length: Any) -> SafetyParams:
    """``control.safety`` (none | barrier) and the ``safety:`` section (lengths in the file's units)."""
    kind = rd.choice(ctl.get('safety', 'none'), 'control.safety', [k.value for k in SafetyKind])
    if 'safety' in top:
        inlined['safety'] = _include(top['safety'], includes, rd, 'safety')
    raw = rd.section(inlined.get('safety', {}), 'safety', 'safety')
    values: dict[str, Any] = {'kind': kind, 'body_radius': body_radius}
    for key in ('margin', 'wall_margin', 'sensing_radius', 'projection_distance', 'obstacle_radius'):
        if key in raw:
            values[key] = length(raw[key], f'safety.{key}', positive=key in ('sensing_radius', 'projection_distance'),
                                 non_negative=True)
    if 'gain' in raw:
        values['gain'] = rd.number(raw['gain'], 'safety.gain', positive=True)
    if 'right_hand_bias' in raw:
        values['right_hand_bias'] = rd.number(raw['right_hand_bias'], 'safety.right_hand_bias', non_negative=True)
    for key, positive in (('escape_after', False), ('escape_for', True)):
        if key in raw:
            values[key] = rd.number(raw[key], f'safety.{key}', positive=positive, non_negative=True)
    if 'escape_speed' in raw:
        values['escape_speed'] = length(raw['escape_speed'], 'safety.escape_speed', positive=True, non_negative=True)
    if 'walls' in raw:
        values['walls'] = rd.choice(raw['walls'], 'safety.walls', [w.value for w in WallMode])
    try:
        return SafetyParams(**values)
    except ValueError as exc:
        raise rd.fail('safety', str(exc)) from None


def _refuse_implausible(rd: _Reader, sc: Scenario, shown: Any) -> None:
    """Refuse goals, boxes and durations that are valid numbers but cannot make a sensible run.

    ``shown(metres)`` formats a length in the file's units.
    """
    arena, run, dt = sc.arena, sc.run, sc.control.dt
    tol = ARENA_TOLERANCE
    if sc.body_radius > 0:
        min_gap, why = 2.0 * sc.body_radius, 'closer than the robot body diameter (2 x robot.body_radius)'
    else:
        min_gap, why = POINT_SEPARATION, 'on the same point'
    for k, phase in enumerate(sc.formation.phases):
        where = f'phases[{k}].desired'
        desired = np.asarray(phase.desired, dtype=float)
        outside = ((desired[:, 0] < -tol) | (desired[:, 0] > arena.width + tol)
                   | (desired[:, 1] < -tol) | (desired[:, 1] > arena.height + tol))
        if np.any(outside):
            i = int(np.flatnonzero(outside)[0])
            raise rd.fail(f'{where}[{i}]', f'({shown(desired[i, 0])}, {shown(desired[i, 1])}) is outside the arena '
                                           f'[0, {shown(arena.width)}] x [0, {shown(arena.height)}]')
        gaps = np.linalg.norm(desired[:, None, :] - desired[None, :, :], axis=-1)
        gaps[np.tril_indices(sc.num_agents)] = np.inf
        if np.any(gaps < min_gap):
            i, j = (int(v) for v in np.argwhere(gaps < min_gap)[0])
            raise rd.fail(where, f'agents {i} and {j} are {shown(gaps[i, j])} apart, {why}')
        if run.mode == 'free' and phase.start_tick * dt >= run.wall_timeout:
            raise rd.fail(f'phases[{k}].start_tick', f'starts at {phase.start_tick * dt:g} s, after run.wall_timeout '
                                                     f'({run.wall_timeout:g} s): a free run never gets there')
    last_start = sc.formation.phases[-1].start_tick
    if last_start + run.max_ticks > MAX_RUN_TICKS:
        raise rd.fail('run.max_ticks', f'the run would last {last_start + run.max_ticks} ticks (the last phase starts '
                                       f'at tick {last_start}), more than {MAX_RUN_TICKS}')
    box_limit = BOX_FRACTION * min(arena.width, arena.height)
    if run.convergence_box > box_limit:
        raise rd.fail('run.convergence_box', f'{shown(run.convergence_box)} is larger than {BOX_FRACTION:.0%} of the '
                                             f"arena's shorter side ({shown(box_limit)}): every start would count "
                                             'as converged')
    if sc.control.dead_zone >= run.convergence_box:
        raise rd.fail('control.dead_zone', f'{shown(sc.control.dead_zone)} is not smaller than run.convergence_box '
                                           f'({shown(run.convergence_box)}): a robot may park outside its box')
    if run.mode == 'free' and run.command_timeout < 2.0 * dt:
        raise rd.fail('run.command_timeout', f'{run.command_timeout:g} s is shorter than two control periods '
                                             f'({2.0 * dt:g} s): free-running robots would stop between commands')


def load_raw(path: str | Path) -> dict[str, Any]:
    """The YAML mapping of a scenario file (a regular file of at most 1 MiB), or a clear error."""
    path = Path(path)
    try:
        data = load(read_regular_file(path))
    except YamlError as exc:
        raise _error(str(path), exc.where or '(file)', exc.what) from None
    if not isinstance(data, dict):
        raise _error(str(path), '(top level)', f'must be a mapping, got {_kind(data)}')
    return data


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str], source: str = '<overrides>') -> dict[str, Any]:
    """A copy of ``raw`` with ``key=value`` or ``section.key=value`` overrides; values are parsed as YAML."""
    out = copy.deepcopy(dict(raw))
    for item in overrides:
        key, sep, value = item.partition('=')
        parts = key.split('.')
        if not sep or not key or len(parts) > 2:
            raise _error(source, f'--set {short(item)}', 'an override must look like section.key=value')
        node: dict[str, Any] = out
        if len(parts) == 2:
            child = node.setdefault(parts[0], {})
            if not isinstance(child, dict):
                raise _error(source, f'--set {one_line(key, 60)}', f'{one_line(parts[0], 40)} is not a section here')
            node = child
        try:
            node[parts[-1]] = load(value, limit=MAX_BYTES)
        except YamlError as exc:
            raise _error(source, f'--set {one_line(key, 60)}', f'value: {exc}') from None
    return out


def load_scenario(path: str | Path, overrides: Sequence[str] = (), include_root: str | Path | None = None) -> Scenario:
    """Load, override and validate a scenario file. Raises :class:`ScenarioError`.

    ``include_root``: the tree included files must be in (besides the repository's ``config/``);
    default :func:`config_tree` of the scenario's directory. ``'/'`` allows any file.
    """
    path = Path(path)
    raw = apply_overrides(load_raw(path), overrides, source=str(path))
    try:
        return parse_scenario(raw, source=str(path), base=path.parent, include_root=include_root)
    except ScenarioError as exc:
        blame = _blame_override(str(exc), str(path), overrides)
        if blame:
            raise ScenarioError(f'{exc} ({blame})') from None
        raise


def _blame_override(message: str, source: str, overrides: Sequence[str]) -> str:
    """Which ``--set`` gave the field an error names, and the section key the user may have meant
    (``--set safety=none`` sets the top-level ``safety`` include, not ``control.safety``); '' if none."""
    prefix = f'{one_line(source, 1000)}: '
    if not message.startswith(prefix):
        return ''
    where = message[len(prefix):].split(': ', 1)[0]
    for item in reversed(overrides):  # the last override of a key is the one in force
        key = item.partition('=')[0]
        if where == key or where.startswith((key + '.', key + '[')):
            text = f'set by --set {one_line(key, 60)}'
            if '.' not in key:
                meant = [f'{section}.{key}' for section, keys in _SCHEMA.items() if section and key in keys]
                if meant:
                    text += f'; did you mean --set {meant[0]}=...?'
            return text
    return ''


def resolved_yaml(scenario: Scenario) -> str:
    """The scenario's YAML with included files inlined: self-contained, loadable without its folder."""
    return dump(dict(scenario.raw))


def write_resolved(scenario: Scenario, path: str | Path) -> Path:
    """Write :func:`resolved_yaml` to ``path``, so that a run directory is self-contained."""
    path = Path(path)
    path.write_text(resolved_yaml(scenario))
    return path


def scenario_from_yaml(text: str, source: str = '<scenario>') -> Scenario:
    """Parse a self-contained scenario (e.g. the copy recorded in a bag). Raises ScenarioError."""
    try:
        raw = load(text)
    except YamlError as exc:
        raise _error(source, exc.where or '(text)', exc.what) from None
    return parse_scenario(raw, source=source)
