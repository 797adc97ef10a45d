"""The hardware file (config/hardware/epuck.yaml): which robot each agent is and how to reach it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from epuck_bridge.kinematics import GENERATIONS, max_steps_per_second


class HardwareError(ValueError):
    """A hardware file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class RobotLink:
    agent: int
    device: str  # /dev/rfcommN, bt:MAC or tcp:HOST:PORT
    mac: str = ''


@dataclass(frozen=True)
class Hardware:
    generation: str
    command_rate: float
    watchdog: float
    robots: tuple[RobotLink, ...]

    @property
    def max_steps_per_second(self) -> int:
        return max_steps_per_second(self.generation)


_TOP = {'generation', 'command_rate', 'watchdog', 'robots'}
_ROBOT = {'agent', 'device', 'mac'}


def parse_hardware(raw: Any, source: str, num_agents: int) -> Hardware:
    """Validate a hardware mapping for a run of ``num_agents`` agents."""
    def fail(where: str, message: str) -> HardwareError:
        return HardwareError(f'{source}: {where}: {message}')

    if not isinstance(raw, dict):
        raise fail('(top level)', 'must be a mapping')
    for key in raw:
        if key not in _TOP:
            raise fail(str(key), f'unknown key (allowed: {", ".join(sorted(_TOP))})')
    generation = raw.get('generation', 'epuck1')
    if generation not in GENERATIONS:
        raise fail('generation', f"must be {' or '.join(GENERATIONS)}, got {generation!r}")
    rate = raw.get('command_rate', 20.0)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or not 0 < rate <= 100:
        raise fail('command_rate', f'must be a number in (0, 100] Hz, got {rate!r}')
    watchdog = raw.get('watchdog', 0.25)
    if isinstance(watchdog, bool) or not isinstance(watchdog, (int, float)) or not 0 < watchdog <= 0.3:
        raise fail('watchdog', f'must be in (0, 0.3] s, got {watchdog!r}')
    robots_raw = raw.get('robots')
    if not isinstance(robots_raw, list) or not robots_raw:
        raise fail('robots', 'must be a non-empty list')
    robots = []
    for k, item in enumerate(robots_raw):
        where = f'robots[{k}]'
        if not isinstance(item, dict):
            raise fail(where, 'must be a mapping')
        for key in item:
            if key not in _ROBOT:
                raise fail(f'{where}.{key}', f'unknown key (allowed: {", ".join(sorted(_ROBOT))})')
        agent, device = item.get('agent'), item.get('device')
        if isinstance(agent, bool) or not isinstance(agent, int) or not 0 <= agent < num_agents:
            raise fail(f'{where}.agent', f'must be an agent of the scenario (0..{num_agents - 1}), got {agent!r}')
        if not isinstance(device, str) or not device:
            raise fail(f'{where}.device', 'missing: /dev/rfcommN, bt:MAC or tcp:HOST:PORT')
        robots.append(RobotLink(agent, device, str(item.get('mac', ''))))
    agents = sorted(r.agent for r in robots)
    if agents != list(range(num_agents)):
        raise fail('robots', f'must list every agent 0..{num_agents - 1} once, got {agents}')
    return Hardware(generation, float(rate), float(watchdog), tuple(robots))


def load_hardware(path: str | Path, num_agents: int) -> Hardware:
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise HardwareError(f'{path}: cannot read: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise HardwareError(f'{path}: not valid YAML: {exc}') from None
    return parse_hardware(raw, str(path), num_agents)
