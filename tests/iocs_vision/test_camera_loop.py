"""Scenario A through the camera: sim -> rendered frames -> vision node -> agents -> sim (real DDS)."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import SCENARIOS, processes_mentioning

from iocs_bringup.analysis import analyze
from iocs_bringup.bagread import extract_run, read_bag
from iocs_bringup.orchestrator import run
from iocs_vision.config import CameraConfigError


def largest_move(truth):
    """How far any robot got from where it was first seen [m] (truth (T, N, 3), NaN where missing)."""
    out = 0.0
    for i in range(truth.shape[1]):
        seen = truth[np.isfinite(truth[:, i, 0]), i, :2]
        if len(seen):
            out = max(out, float(np.max(np.hypot(*(seen - seen[0]).T))))
    return out


def largest_turn(truth):
    """How far any robot turned from its first seen heading [rad] (unwrapped)."""
    out = 0.0
    for i in range(truth.shape[1]):
        seen = np.unwrap(truth[np.isfinite(truth[:, i, 2]), i, 2])
        if len(seen):
            out = max(out, float(np.max(np.abs(seen - seen[0]))))
    return out


def vision_of(result):
    data = extract_run(read_bag(result.bag_path))
    assert data.truth is not None
    return data, analyze(data).summary['vision']


def test_lockstep_camera_loop_converges_identically_run_after_run(tmp_path, domain_id):
    """Lock-step through the camera: the simulator waits for the commands of the vision node's poses of
    tick k, the frames are rendered with noise seeded by the tick: the same run every time, whatever the load."""
    results = [run(SCENARIOS / 'paper_static.yaml', output_dir=tmp_path / str(k), domain_id=domain_id, camera=True,
                   progress=lambda _line: None) for k in range(2)]
    for result in results:
        assert processes_mentioning(result.run_dir) == []
        assert result.reason == 'converged', result.reason
        assert result.mode == 'lockstep' and result.backend == 'sim+camera'
    first, second = results
    assert first.converged_tick == second.converged_tick
    assert first.at_convergence['poses'] == second.at_convergence['poses']  # judged on the true poses
    logs = Path(first.run_dir) / 'logs'
    assert '30 px markers' in (logs / 'vision.log').read_text()  # the e-puck's body, from the scenario
    recorded = yaml.safe_load((Path(first.run_dir) / 'scenario.yaml').read_text())
    assert recorded['run']['sim_collisions'] is True
    # The agents were fed by the vision node: measured poses, close to the truth but not equal to it.
    data, vision = vision_of(first)
    for agent in map(str, range(4)):
        seen = vision[agent]
        assert seen['found_fraction'] >= 0.95, vision
        assert 0 < seen['position_error_m']['median'] <= 0.003  # 1.2 px at 2.5 mm/px; measured 1.1-1.5 mm
        assert seen['heading_error_rad']['median'] <= 0.03  # measured 0.013-0.015
    ticks = data.num_ticks
    assert ticks >= first.converged_tick


def test_free_running_camera_loop_closes(tmp_path, domain_id):
    """As hardware does: frames at 50 Hz, newest only. Only the wiring is checked here: how far the
    formation gets in 3 s of wall time depends on the machine's load."""
    result = run(SCENARIOS / 'paper_static.yaml', ['run.mode=free', 'run.max_ticks=150'], output_dir=tmp_path,
                 domain_id=domain_id, camera=True, progress=lambda _line: None)
    assert processes_mentioning(result.run_dir) == []
    assert result.reason in ('max_ticks', 'converged'), result.reason
    data, vision = vision_of(result)
    for agent in map(str, range(4)):  # how many frames get through depends on the load: some must
        assert vision[agent]['position_error_m']['n'] >= 10, vision
        assert vision[agent]['position_error_m']['median'] <= 0.003, vision
    assert largest_move(data.truth) > 0.01  # the agents drove the simulated robots on what the camera saw


def test_emulated_robots_through_the_camera(tmp_path, domain_id):
    """The whole hardware path, emulated: emulators' true poses -> rendered camera -> vision node ->
    agents -> bridges -> ptys -> emulated wheels."""
    result = run(SCENARIOS / 'epuck_static.yaml', ['run.max_ticks=400'], output_dir=tmp_path, domain_id=domain_id,
                 hardware='emulated', camera=True, progress=lambda _line: None)
    assert processes_mentioning(result.run_dir) == []
    assert result.backend == 'emulated+camera' and result.reason in ('max_ticks', 'converged'), result.reason
    data, vision = vision_of(result)
    for agent in map(str, range(4)):
        assert vision[agent]['position_error_m']['n'] >= 10, vision
        assert vision[agent]['position_error_m']['median'] <= 0.004, vision
    odom = [t for t in data.contents.topics if t.endswith('/odom')]
    assert len(odom) == 4  # the bridges drove the emulated robots
    # In the first seconds the turn-in-place reference may only turn them towards their targets.
    assert largest_move(data.truth) > 0.005 or largest_turn(data.truth) > 0.5


def test_camera_switch_refuses_what_it_cannot_run(tmp_path, domain_id):
    webcam = tmp_path / 'webcam.yaml'
    webcam.write_text(yaml.safe_dump({'source': '0'}))
    with pytest.raises(CameraConfigError, match='source: the rendered camera needs source: topic'):
        run(SCENARIOS / 'paper_static.yaml', output_dir=tmp_path, domain_id=domain_id, camera=True,
            camera_file=webcam, progress=lambda _line: None)
    assert not any(tmp_path.glob('paper_static-*'))  # refused before anything was started or written


def test_a_robot_out_of_view_is_named_in_the_progress(tmp_path, domain_id):
    # Agent 0 starts outside the rendered camera's view: the vision node never finds it, the agents
    # that observe it stop (stale input), the progress says which robot is not seen, and the run ends
    # as stalled with that reason (not at the wall timeout).
    lines = []
    poses = [[-200, 240, 0.0], [200, 120, 1.0], [320, 360, -2.0], [480, 160, 3.0]]  # px; the view ends at -60
    result = run(SCENARIOS / 'paper_static.yaml', [f'initial.poses={poses}', 'run.wall_timeout=120'],
                 output_dir=tmp_path, domain_id=domain_id, camera=True, progress=lines.append)
    assert processes_mentioning(result.run_dir) == []
    assert result.reason.startswith('stalled: agent(s) 0 had no pose for 5 s'), result.reason
    assert result.exit_code == 1
    assert any('no pose for > 1 s of agent(s) 0:' in line for line in lines), lines
