"""bench/scale.py's figures from a free-running bag, on arrays made up for the purpose."""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import REPO

_spec = importlib.util.spec_from_file_location('bench_scale', REPO / 'bench' / 'scale.py')
assert _spec is not None and _spec.loader is not None
scale = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scale)

MS = 1_000_000
TICK = 20 * MS


def run_data(ticks: int = 6, pose_lag_ms: tuple[float, ...] = (1.0, 6.0), command_ms: float = 15.0) -> SimpleNamespace:
    """Two agents; the simulator steps every 20 ms and its poses reach the recorder ``pose_lag_ms``
    after the step (it publishes them one after another); every command ``command_ms`` after it."""
    n = len(pose_lag_ms)
    stamps = np.arange(ticks, dtype=np.int64)[:, None] * TICK + np.zeros(n, dtype=np.int64)
    return SimpleNamespace(
        pose_stamp_ns=stamps,
        pose_receive_ns=stamps + (np.array(pose_lag_ms) * MS).astype(np.int64),
        commands=np.full((ticks, n, 2), 0.1),
        command_receive_ns=stamps + int(command_ms * MS),
        psi=np.zeros((ticks, n)))


def test_commands_within_the_tick_count_in_both_readings():
    figures = scale.tick_figures(run_data())
    assert figures['ticks_published'] == 4  # the first and the last tick are cut
    assert figures['every_agent_fraction'] == 1.0
    assert figures['every_agent_in_time_fraction'] == 1.0
    assert figures['stamp_to_command_p99_ms'] == pytest.approx(15.0)


def test_a_command_after_the_next_step_is_late_even_before_the_agents_next_pose():
    data = run_data()
    # Agent 1's command of tick 2 arrives 23 ms after the step: after the simulator's next step (20 ms),
    # before agent 1's next pose reaches the recorder (26 ms), so the bag still matches it to tick 2.
    data.command_receive_ns[2, 1] = 2 * TICK + 23 * MS
    figures = scale.tick_figures(data)
    assert figures['every_agent_fraction'] == 1.0
    assert figures['every_agent_in_time_fraction'] == 0.75
    assert figures['agent_tick_in_time_fraction'] == 7 / 8


def test_a_missing_state_or_command_is_a_miss_in_both_readings():
    data = run_data()
    data.psi[1, 0] = np.nan
    data.commands[3, 1] = np.nan
    data.command_receive_ns[3, 1] = -1
    figures = scale.tick_figures(data)
    assert figures['every_agent_fraction'] == 0.5
    assert figures['every_agent_in_time_fraction'] == 0.5


def test_the_next_step_is_the_next_tick_the_simulator_published():
    """Tick 3 was skipped by the simulator (no poses); agent 1's pose of tick 5 was not recorded. The
    next step of tick 2 is tick 4's (80 ms), of tick 4 tick 5's (100 ms, from agent 0's pose)."""
    data = run_data(ticks=7)
    data.pose_stamp_ns[3] = data.pose_receive_ns[3] = data.command_receive_ns[3] = -1
    data.commands[3] = np.nan
    data.psi[3] = np.nan
    data.pose_stamp_ns[5, 1] = data.pose_receive_ns[5, 1] = -1
    data.command_receive_ns[2] = (65 * MS, 85 * MS)  # in time (before 80 ms), late
    data.command_receive_ns[4] = (105 * MS, 95 * MS)  # late (after 100 ms), in time
    figures = scale.tick_figures(data)
    assert figures['ticks_published'] == 4  # 1, 2, 4, 5
    assert figures['every_agent_fraction'] == 1.0
    assert figures['every_agent_in_time_fraction'] == 0.5
    assert figures['agent_tick_in_time_fraction'] == 6 / 8
