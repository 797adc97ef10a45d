"""Reading bags into arrays: sized by what was recorded, never by a stamp's value."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS
from geometry_msgs.msg import Twist
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from iocs_agent import names
from iocs_agent.conversions import formation_to_msg, ns_to_stamp, pose_to_msg
from iocs_agent.scenario import load_scenario, resolved_yaml
from iocs_bringup.analysis import analyze
from iocs_bringup.bag import BagWriter, make_qos
from iocs_bringup.bagread import OUTLIER_MARGIN_S, extract_run, read_bag

WALL_T0 = 1_700_000_000_000_000_000  # ns: a free-running run's goal stamp (wall time)
TICKS = 120


def write_run_bag(path: Path, mode: str, ticks: int = TICKS, outliers: dict[int, float] | None = None,
                  truth: bool = False, omega: float | None = None, scenario_name: str = 'paper_static',
                  poses_at: Callable[[int], np.ndarray] | None = None) -> Path:
    """A bag like a run's: goal, scenario, poses of every agent for ``ticks`` ticks (and /clock in
    lock-step). ``poses_at(k)``: the (N, 3) poses of tick k (default: a drift from the scenario's
    initial draw, turning 0.1 rad per tick). ``outliers``: agent -> seconds beyond the last tick of
    one extra pose, received then. ``truth``: the poses go to /sim/truth and the recorded poses are
    the truth shifted by 5 mm in x, with agent 1 unseen for ticks 30-59 (a vision gap).
    ``omega``: a command per pose with this angular velocity [rad/s]."""
    scenario = load_scenario(SCENARIOS / f'{scenario_name}.yaml', [f'run.mode={mode}'])
    dt_ns = int(round(scenario.control.dt * 1e9))
    t0 = 0 if mode == 'lockstep' else WALL_T0
    recv0 = WALL_T0  # the recorder's clock is wall time in both modes
    writer = BagWriter(path)
    volatile, latched = [make_qos(True, False, 10)], [make_qos(True, True, 1)]
    writer.add_topic(names.GOAL_TOPIC, 'iocs_msgs/msg/FormationGoal', latched)
    writer.add_topic(names.SCENARIO_TOPIC, 'std_msgs/msg/String', latched)
    if mode == 'lockstep':
        writer.add_topic(names.CLOCK_TOPIC, 'rosgraph_msgs/msg/Clock', volatile)
    for i in range(scenario.num_agents):
        writer.add_topic(names.pose_topic(i), 'geometry_msgs/msg/PoseStamped', volatile)
        writer.add_topic(names.cmd_topic(i), 'geometry_msgs/msg/Twist', volatile)
        if truth:
            writer.add_topic(names.truth_topic(i), 'geometry_msgs/msg/PoseStamped', volatile)
    writer.write(names.SCENARIO_TOPIC, recv0, serialize_message(String(data=resolved_yaml(scenario))))
    writer.write(names.GOAL_TOPIC, recv0, serialize_message(formation_to_msg(scenario.formation, scenario.control.dt,
                                                                             t0)))
    start = scenario.initial.draw(scenario.num_agents)
    if poses_at is None:
        def poses_at(k: int) -> np.ndarray:
            return start + np.array([0.001 * k, 0.0005 * k, 0.1 * k])
    for k in range(ticks):
        # Lock-step runs faster than real time (here 7 ms per 20 ms tick); free-running in real time.
        recv = recv0 + k * (7_000_000 if mode == 'lockstep' else dt_ns) + 1_000_000
        stamp = t0 + k * dt_ns
        if mode == 'lockstep':
            writer.write(names.CLOCK_TOPIC, recv, serialize_message(Clock(clock=ns_to_stamp(stamp))))
        for i, pose in enumerate(poses_at(k)):
            if truth:
                writer.write(names.truth_topic(i), recv, serialize_message(pose_to_msg(pose, stamp)))
                if i == 1 and 30 <= k < 60:
                    continue
                pose = pose + np.array([0.005, 0.0, 0.0])
            writer.write(names.pose_topic(i), recv, serialize_message(pose_to_msg(pose, stamp)))
            if omega is not None:
                cmd = Twist()
                cmd.angular.z = omega
                writer.write(names.cmd_topic(i), recv + 500_000, serialize_message(cmd))
            if k == ticks - 1 and i in (outliers or {}):
                future = stamp + int(outliers[i] * 1e9)
                writer.write(names.pose_topic(i), recv, serialize_message(pose_to_msg(pose, future)))
    writer.close()
    return path


@pytest.mark.parametrize('mode', ['free', 'lockstep'])
def test_poses_stamped_far_in_the_future_are_dropped_and_counted(tmp_path, mode):
    bag = write_run_bag(tmp_path / 'bag', mode, outliers={1: 1e8, 2: 1000.0})
    run = extract_run(read_bag(bag))
    assert run.num_ticks == TICKS  # not 50,000 nor 5e9 ticks
    assert run.dropped == {'pose': 2}
    assert len(run.notes) == 1 and 'dropped 2 pose messages' in run.notes[0]
    assert f'the last tick recorded, {TICKS - 1}' in run.notes[0]
    assert 'the furthest was 100000000.0 s after the end of the recording' in run.notes[0]
    # The outliers took nothing away from the poses really recorded.
    assert np.isfinite(run.poses[..., 0]).all()
    a = analyze(run)
    assert a.summary['ticks_recorded'] == TICKS
    assert a.summary['dropped_messages'] == {'pose': 2}
    assert 'dropped 2 pose messages' in a.summary['note']


def test_a_stamp_within_the_margin_is_kept(tmp_path):
    bag = write_run_bag(tmp_path / 'bag', 'free', outliers={0: OUTLIER_MARGIN_S / 2})
    run = extract_run(read_bag(bag))
    assert run.dropped == {} and run.notes == []
    assert run.num_ticks == TICKS + int(round(OUTLIER_MARGIN_S / 2 / 0.02))


def test_analyze_of_a_bag_with_a_1e8_s_stamp_stays_small(tmp_path):
    """The whole `iocs analyze` in a process limited to 4 GiB of address space (the old reader tried 447 GiB)."""
    bag = write_run_bag(tmp_path / 'run' / 'bag', 'free', outliers={3: 1e8})
    limit = 4 * 1024**3
    code = (f'import resource, sys\nresource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))\n'
            'from iocs_bringup.cli import main\nsys.exit(main(sys.argv[1:]))')
    proc = subprocess.run([sys.executable, '-c', code, 'analyze', str(bag), '--no-animation'], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert 'dropped 1 pose message' in proc.stdout
    summary = (tmp_path / 'run' / 'analysis' / 'summary.md').read_text()
    assert 'dropped 1 pose message' in summary and f'ticks recorded: {TICKS}' in summary


def test_truth_is_read_beside_the_vision_poses(tmp_path):
    run = extract_run(read_bag(write_run_bag(tmp_path / 'bag', 'free', truth=True)))
    assert run.truth is not None and np.isfinite(run.truth[..., 0]).all()
    assert np.isnan(run.poses[30:60, 1, 0]).all() and np.isfinite(run.poses[60:, 1, 0]).all()
    assert run.poses[0, 0, 0] - run.truth[0, 0, 0] == pytest.approx(0.005)
