"""Scenario files: loading, validation and conversion to SI units.

A scenario YAML describes one experiment: the agents, graph, goal phases, gains, control variant,
initial conditions and how to run it. Lengths in the file are in ``units`` (``px`` for the paper's
640x480 camera plane, or ``m``) and are converted to metres here, once, with ``metres_per_pixel``.
Everything the rest of the system sees is SI. Any problem raises :class:`ScenarioError` naming the
file and the field, before anything starts.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from iocs_agent.formation import Formation, Phase, two_predecessor_graph
from iocs_agent.kinematics import WheelLimits
from iocs_agent.law import ControlParams, EstimateInit, Gains, Reference, Strategy
from iocs_agent.units import px_to_m

FloatArray = NDArray[np.float64]

MODES = ('lockstep', 'free')


class ScenarioError(ValueError):
    """A scenario file or value that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Arena:
    """The field the camera sees: ``[0, width] x [0, height]`` [m]."""

    width: float
    height: float
    enforce_bounds: bool = False


@dataclass(frozen=True)
class InitialConditions:
    """How the first poses are chosen: explicit ``poses`` (N, 3), else a seeded uniform draw."""

    seed: int
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    leader_heading: float
    poses: FloatArray | None = None

    def draw(self, num_agents: int, rounds: int | None = None, seed: int | None = None,
             min_separation: float = 0.0) -> FloatArray:
        """Initial poses (N, 3), or (rounds, N, 3) when ``rounds`` is given; world frame, m and rad.

        Positions are uniform in the ranges, headings uniform in [-pi, pi), the leader's heading is
        ``leader_heading``. Explicit ``poses`` are returned as they are (repeated over rounds).
        ``min_separation`` [m] > 0 redraws until no two robots are closer (the paper's point robots
        may overlap; real ones and their camera markers may not); the default keeps the paper's draw.
        """
        if min_separation > 0 and self.poses is None:
            rng = np.random.default_rng(self.seed if seed is None else seed)
            out = []
            for _ in range(1 if rounds is None else rounds):
                for _attempt in range(10_000):
                    candidate = self.draw(num_agents, seed=int(rng.integers(2**31)))
                    gaps = np.linalg.norm(candidate[:, None, :2] - candidate[None, :, :2], axis=-1)
                    if np.all(gaps[np.triu_indices(num_agents, 1)] >= min_separation):
                        out.append(candidate)
                        break
                else:
                    raise ScenarioError(f'cannot place {num_agents} robots {min_separation} m apart in the ranges')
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
        'control': False, 'robot': True, 'initial': True, 'run': False,
    },
    'arena': {'width': True, 'height': True, 'enforce_bounds': False},
    'gains': {'k_theta': True, 'k_p_hat': True, 'k_p': True, 'k_v': True, 'k_omega': True},
    'control': {
        'dt': False, 'update_step': False, 'iocs': False, 'strategy': False, 'reference': False,
        'dead_zone': False, 'nid_offset': False, 'nid_max_speed': False, 'estimate_init': False,
        'saturate_commands': False,
    },
    'robot': {'name': False, 'axle_length': True, 'max_wheel_speed': True, 'wheel_diameter': False,
              'steps_per_revolution': False, 'max_steps_per_second': False, 'body_radius': False},
    'initial': {'seed': False, 'x_range': False, 'y_range': False, 'leader_heading': False, 'poses': False},
    'run': {'mode': False, 'max_ticks': False, 'convergence_box': False, 'wall_timeout': False,
            'command_timeout': False, 'sim_saturation': False, 'sim_collisions': False},
    'graph': {'edges': True},
    'phase': {'start_tick': True, 'desired': True},
}


class _Reader:
    """Reads typed values out of the raw mapping, naming the file and field on error."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, message: str) -> ScenarioError:
        return ScenarioError(f'{self.source}: {where or "(top level)"}: {message}')

    def section(self, data: Any, where: str, schema: str) -> dict[str, Any]:
        if not isinstance(data, Mapping):
            raise self.fail(where, f'must be a mapping, got {type(data).__name__}')
        allowed = _SCHEMA[schema]
        for key in data:
            if key not in allowed:
                raise self.fail(_join(where, str(key)), f'unknown key (allowed: {", ".join(sorted(allowed))})')
        for key, required in allowed.items():
            if required and key not in data:
                raise self.fail(_join(where, key), 'missing')
        return dict(data)

    def number(self, value: Any, where: str, positive: bool = False, non_negative: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f'must be a number, got {value!r}')
        if not math.isfinite(value):
            raise self.fail(where, f'must be finite, got {value!r}')
        if positive and value <= 0:
            raise self.fail(where, f'must be positive, got {value!r}')
        if non_negative and value < 0:
            raise self.fail(where, f'must not be negative, got {value!r}')
        return float(value)

    def integer(self, value: Any, where: str, minimum: int = 0) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(where, f'must be an integer, got {value!r}')
        if value < minimum:
            raise self.fail(where, f'must be at least {minimum}, got {value!r}')
        return int(value)

    def boolean(self, value: Any, where: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(where, f'must be true or false, got {value!r}')
        return value

    def text(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise self.fail(where, f'must be a string, got {value!r}')
        return value

    def choice(self, value: Any, where: str, choices: Sequence[str]) -> str:
        if value not in choices:
            raise self.fail(where, f'must be one of {", ".join(choices)}, got {value!r}')
        return str(value)

    def matrix(self, value: Any, where: str, rows: int | None, cols: int) -> FloatArray:
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise self.fail(where, 'must be a list')
        if rows is not None and len(value) != rows:
            raise self.fail(where, f'must have {rows} entries (one per agent), got {len(value)}')
        out = np.empty((len(value), cols))
        for r, row in enumerate(value):
            if not isinstance(row, Sequence) or isinstance(row, str) or len(row) != cols:
                raise self.fail(f'{where}[{r}]', f'must be a list of {cols} numbers, got {row!r}')
            for c, item in enumerate(row):
                out[r, c] = self.number(item, f'{where}[{r}][{c}]')
        return out

    def pair(self, value: Any, where: str) -> tuple[float, float]:
        m = self.matrix([value], where, 1, 2)[0]
        if m[0] > m[1]:
            raise self.fail(where, f'lower bound {m[0]} above upper bound {m[1]}')
        return float(m[0]), float(m[1])


def _join(where: str, key: str) -> str:
    return f'{where}.{key}' if where else key


def _include(value: Any, base: Path | None, reader: _Reader, where: str) -> Any:
    """A string value names a YAML file relative to the scenario file; its content replaces it."""
    if not isinstance(value, str):
        return value
    path = Path(value)
    if not path.is_absolute() and base is not None:
        path = base / path
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise reader.fail(where, f'cannot read included file {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise reader.fail(where, f'included file {path} is not valid YAML: {exc}') from None


def parse_scenario(raw: Any, source: str = '<scenario>', base: Path | None = None) -> Scenario:
    """Validate a scenario mapping (as loaded from YAML) and convert it to SI.

    Args:
        raw: the loaded YAML document.
        source: name of the file, used in error messages.
        base: directory against which included files (``gains``, ``graph``, ``robot``) resolve.

    Raises:
        ScenarioError: on any unknown key, missing field, wrong type, non-finite number, bad graph
            or count mismatch.
    """
    rd = _Reader(source)
    top = rd.section(raw, '', '')
    name = rd.text(top['name'], 'name')
    units = rd.choice(top['units'], 'units', ('px', 'm'))
    if units == 'px':
        if 'metres_per_pixel' not in top:
            raise rd.fail('metres_per_pixel', 'missing (required when units is px)')
        scale = rd.number(top['metres_per_pixel'], 'metres_per_pixel', positive=True)
    else:
        scale = rd.number(top.get('metres_per_pixel', 1.0), 'metres_per_pixel', positive=True)
    length_scale = scale if units == 'px' else 1.0

    def length(value: Any, where: str, **kw: bool) -> float:
        return float(px_to_m(rd.number(value, where, **kw), length_scale))

    n = rd.integer(top['agents'], 'agents', minimum=1)

    arena_raw = rd.section(top['arena'], 'arena', 'arena')
    arena = Arena(
        width=length(arena_raw['width'], 'arena.width', positive=True),
        height=length(arena_raw['height'], 'arena.height', positive=True),
        enforce_bounds=rd.boolean(arena_raw.get('enforce_bounds', False), 'arena.enforce_bounds'),
    )

    if top['graph'] == 'two_predecessor':
        edges = two_predecessor_graph(n)
    else:
        graph = rd.section(_include(top['graph'], base, rd, 'graph'), 'graph', 'graph')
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
        phases.append(Phase(rd.integer(ph['start_tick'], f'{where}.start_tick'), px_to_m(desired, length_scale)))

    try:
        formation = Formation(
            num_agents=n,
            edges=edges,
            phases=tuple(phases),
            desired_heading=rd.number(top.get('desired_heading', 0.0), 'desired_heading'),
        )
    except ValueError as exc:
        field_name = 'phases' if 'phase' in str(exc) else 'graph'
        raise rd.fail(field_name, str(exc)) from None

    gains_raw = rd.section(_include(top['gains'], base, rd, 'gains'), 'gains', 'gains')
    gains = Gains(**{k: rd.number(v, f'gains.{k}', positive=True) for k, v in gains_raw.items()})

    robot_raw = rd.section(_include(top['robot'], base, rd, 'robot'), 'robot', 'robot')
    robot = WheelLimits(
        axle_length=rd.number(robot_raw['axle_length'], 'robot.axle_length', positive=True),
        max_wheel_speed=rd.number(robot_raw['max_wheel_speed'], 'robot.max_wheel_speed', positive=True),
    )

    ctl = rd.section(top.get('control', {}), 'control', 'control')
    nid_max = ctl.get('nid_max_speed')
    control = ControlParams(
        dt=rd.number(ctl.get('dt', 0.02), 'control.dt', positive=True),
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
    def span(key: str, default: tuple[float, float]) -> tuple[float, float]:
        if key not in ini:
            return default
        low, high = px_to_m(rd.pair(ini[key], f'initial.{key}'), length_scale)
        return float(low), float(high)

    x_range = span('x_range', (0.0, arena.width))
    y_range = span('y_range', (0.0, arena.height))
    poses = None
    if 'poses' in ini:
        poses = rd.matrix(ini['poses'], 'initial.poses', n, 3)
        poses[:, :2] = px_to_m(poses[:, :2], length_scale)
    initial = InitialConditions(
        seed=rd.integer(ini.get('seed', 0), 'initial.seed'),
        x_range=x_range,
        y_range=y_range,
        leader_heading=rd.number(ini.get('leader_heading', 0.0), 'initial.leader_heading'),
        poses=poses,
    )

    run_raw = rd.section(top.get('run', {}), 'run', 'run')
    run = RunSettings(
        mode=rd.choice(run_raw.get('mode', 'lockstep'), 'run.mode', MODES),
        max_ticks=rd.integer(run_raw.get('max_ticks', 3000), 'run.max_ticks', minimum=1),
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
    return Scenario(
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
        source=Path(source) if source != '<scenario>' else None,
        raw=copy.deepcopy(dict(top)),
    )


def load_raw(path: str | Path) -> dict[str, Any]:
    """The YAML mapping of a scenario file, with a clear error when it cannot be read or parsed."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f'{path}: cannot read: {exc.strerror}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f'{path}: not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise ScenarioError(f'{path}: (top level): must be a mapping')
    return data


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str], source: str = '<overrides>') -> dict[str, Any]:
    """A copy of ``raw`` with ``section.key=value`` overrides; values are parsed as YAML."""
    out = copy.deepcopy(dict(raw))
    for item in overrides:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise ScenarioError(f'{source}: {item!r}: an override must look like section.key=value')
        parts = key.split('.')
        node: dict[str, Any] = out
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ScenarioError(f'{source}: {key}: {part} is not a section')
            node = child
        try:
            node[parts[-1]] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ScenarioError(f'{source}: {key}: value is not valid YAML: {exc}') from None
    return out


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Load, override and validate a scenario file. Raises :class:`ScenarioError`."""
    path = Path(path)
    raw = apply_overrides(load_raw(path), overrides, source=str(path))
    return parse_scenario(raw, source=str(path), base=path.parent)


def resolved_yaml(scenario: Scenario) -> str:
    """The scenario's YAML with included files inlined: self-contained, loadable without its folder."""
    raw = copy.deepcopy(dict(scenario.raw))
    base = scenario.source.parent if scenario.source else None
    reader = _Reader(str(scenario.source))
    for key in ('gains', 'robot', 'graph'):
        if isinstance(raw.get(key), str) and raw[key] != 'two_predecessor':
            raw[key] = _include(raw[key], base, reader, key)
    return yaml.safe_dump(raw, sort_keys=False)


def write_resolved(scenario: Scenario, path: str | Path) -> Path:
    """Write :func:`resolved_yaml` to ``path``, so that a run directory is self-contained."""
    path = Path(path)
    path.write_text(resolved_yaml(scenario))
    return path


def scenario_from_yaml(text: str, source: str = '<scenario>') -> Scenario:
    """Parse a self-contained scenario (e.g. the copy recorded in a bag). Raises ScenarioError."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f'{source}: not valid YAML: {exc}') from None
    return parse_scenario(raw, source=source)
