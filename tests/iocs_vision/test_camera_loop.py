"""Scenario A through the camera: sim -> rendered frames -> vision node -> agents -> sim (real DDS)."""

from pathlib import Path

import pytest
import yaml
from conftest import SCENARIOS, processes_mentioning

from iocs_bringup.analysis import analyze
from iocs_bringup.bagread import extract_run, read_bag
from iocs_bringup.orchestrator import run
from iocs_vision.config import CameraConfigError


def test_scenario_a_converges_with_the_vision_node_in_the_loop(tmp_path, domain_id):
    result = run(SCENARIOS / 'paper_static.yaml', output_dir=tmp_path, domain_id=domain_id, camera=True,
                 progress=lambda _line: None)
    assert processes_mentioning(result.run_dir) == []
    assert result.reason == 'converged', result.reason
    assert result.mode == 'free'
    logs = Path(result.run_dir) / 'logs'
    assert '30 px markers' in (logs / 'vision.log').read_text()  # the e-puck's body, from the scenario
    recorded = yaml.safe_load((Path(result.run_dir) / 'scenario.yaml').read_text())
    assert recorded['run']['sim_collisions'] is True
    # The agents were fed by the vision node: measured poses, close to the truth but not equal to it.
    data = extract_run(read_bag(result.bag_path))
    assert data.truth is not None
    vision = analyze(data).summary['vision']
    for agent in map(str, range(4)):
        seen = vision[agent]
        assert seen['found_fraction'] >= 0.8, vision  # measured 0.995; frames skipped under load count here
        assert 0 < seen['position_error_m']['p50'] <= 0.003  # 1.2 px at 2.5 mm/px; measured 1.1-1.5 mm
        assert seen['heading_error_rad']['p50'] <= 0.03  # measured 0.013-0.015


def test_camera_switch_refuses_what_it_cannot_run(tmp_path, domain_id):
    with pytest.raises(ValueError, match=r'no backend .emulated\+camera.'):
        run(SCENARIOS / 'paper_static.yaml', output_dir=tmp_path, domain_id=domain_id, camera=True,
            hardware='emulated', progress=lambda _line: None)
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
