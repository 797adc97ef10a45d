"""Scenario A on emulated e-pucks: agents -> bridge processes -> ptys -> emulators -> camera -> agents."""

from pathlib import Path

from conftest import SCENARIOS, processes_mentioning
from rosbags.highlevel import AnyReader

from iocs_bringup.orchestrator import run


def test_scenario_a_converges_on_emulated_epucks(tmp_path, domain_id):
    result = run(SCENARIOS / 'epuck_static.yaml', output_dir=tmp_path, domain_id=domain_id, hardware='emulated',
                 progress=lambda _line: None)
    assert result.reason == 'converged', result.reason
    assert result.mode == 'free'
    assert max(result.at_convergence['position_error_m']) <= 0.015 * 2 ** 0.5
    assert processes_mentioning(result.run_dir) == []
    with AnyReader([Path(result.bag_path)]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    # The bridges really drove the robots: odometry from the step counters of every robot.
    assert all(counts[f'/agent_{i}/odom'] > 100 for i in range(4))
    logs = Path(result.run_dir) / 'logs'
    assert all('link to' in (logs / f'bridge_{i}.log').read_text() for i in range(4))
