"""End to end: the orchestrator runs the sim, one process per agent and the recorder over real DDS."""

import contextlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import NEVER_BOX_PX, SCENARIOS, processes_mentioning
from rosbags.highlevel import AnyReader
from rtps_sniffer import RtpsSniffer, external_interfaces

from iocs_agent.scenario import load_scenario
from iocs_bringup.orchestrator import run
from iocs_bringup.rig import RigOptions, rig_for


def recorded_topics(scenario_path: Path) -> set[str]:
    return set(rig_for(load_scenario(scenario_path), 'sim', RigOptions(Path('/tmp'))).record_topics)


def quiet(_line: str) -> None:
    pass


def read_counts(bag: Path) -> dict[str, int]:
    with AnyReader([bag]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def test_lockstep_run_converges_records_and_stays_on_this_machine(scenario_path, tmp_path, domain_id):
    try:
        sniffers = [RtpsSniffer(i) for i in external_interfaces()]
        loopback = RtpsSniffer('lo')
    except PermissionError:
        pytest.skip('raw sockets need root')
    with contextlib.ExitStack() as stack:
        for sniffer in [loopback, *sniffers]:
            stack.enter_context(sniffer)
        result = run(scenario_path, output_dir=tmp_path, domain_id=domain_id, progress=quiet)
    assert result.reason == 'converged' and result.exit_code == 0
    assert 100 <= result.converged_tick <= 300
    assert max(result.at_convergence['position_error_m']) <= 6 * 0.0025 * 2 ** 0.5
    # Every topic, with one message per tick (the recorder may stop a few ticks after convergence).
    counts = read_counts(Path(result.bag_path))
    assert set(counts) == recorded_topics(scenario_path)
    for topic, count in counts.items():
        if topic not in ('/formation_goal', '/iocs/scenario'):
            assert count >= result.converged_tick, topic
    assert counts['/formation_goal'] == 1 and counts['/iocs/scenario'] == 1
    assert processes_mentioning(result.run_dir) == []
    # DDS really ran over loopback, and nothing of it left through the external interfaces.
    assert loopback.rtps > 0
    assert [s.rtps for s in sniffers] == [0] * len(sniffers), [(s.interface, s.rtps) for s in sniffers]


def test_free_running_run_converges(scenario_path, tmp_path, domain_id):
    result = run(scenario_path, ['run.mode=free'], output_dir=tmp_path, domain_id=domain_id, progress=quiet)
    # Wall-clock ticks: on a loaded machine the simulator skips ticks, so how many it takes is not the point.
    assert result.reason == 'converged', result
    counts = read_counts(Path(result.bag_path))
    assert '/clock' not in counts
    assert all(counts[f'/agent_{i}/cmd_vel'] > 0 for i in range(4)), counts
    assert processes_mentioning(result.run_dir) == []


def test_the_paper_dynamic_scenario_converges_through_its_switch(tmp_path, domain_id):
    # The paper's faithful eq. 21 sends the leader 16 m out here before it comes back: a plausible
    # pose for the agents (a bound of 10 arena sizes once stopped this run at tick 71).
    result = run(SCENARIOS / 'paper_dynamic.yaml', output_dir=tmp_path, domain_id=domain_id, record=False,
                 progress=quiet)
    assert result.reason == 'converged', result.reason
    assert 1 in result.phase_ticks and result.max_excursion_m > 10.0


def test_sigint_stops_every_process_and_leaves_a_readable_bag(scenario_path, tmp_path, domain_id, spawn):
    proc = subprocess.Popen(
        [sys.executable, '-m', 'iocs_bringup.cli', 'run', str(scenario_path), '--output', str(tmp_path),
         '--domain-id', str(domain_id), '--set', 'run.max_ticks=100000',
         '--set', f'run.convergence_box={NEVER_BOX_PX}'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    spawn.append(proc)
    deadline = time.monotonic() + 60
    for line in proc.stderr:
        if ': tick ' in line:
            break
        assert time.monotonic() < deadline, 'the run did not start'
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    assert 'INTERRUPTED' in stdout
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert processes_mentioning(str(run_dir)) == []
    counts = read_counts(run_dir / 'bag')
    assert counts['/agent_0/pose'] > 0 and set(counts) == recorded_topics(scenario_path)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_start_up_ends_the_run_as_interrupted(scenario_path, tmp_path, domain_id, spawn, sig):
    proc = subprocess.Popen(
        [sys.executable, '-m', 'iocs_bringup.cli', 'run', str(scenario_path), '--output', str(tmp_path),
         '--domain-id', str(domain_id), '--no-record'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    spawn.append(proc)
    assert proc.stderr is not None
    for line in proc.stderr:
        if 'waiting for the graph' in line:  # every child spawned, none of them necessarily up
            break
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    assert 'INTERRUPTED' in stdout and 'Traceback' not in stderr, stdout + stderr
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert processes_mentioning(str(run_dir)) == []


def test_bad_scenario_is_refused_before_anything_starts(scenario_path, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(scenario_path.read_text().replace('agents: 4', 'agents: 5').replace(
        'gains: ../gains/table1.yaml', f'gains: {scenario_path.parent.parent}/gains/table1.yaml').replace(
        'robot: ../robots/epuck.yaml', f'robot: {scenario_path.parent.parent}/robots/epuck.yaml'))
    out = tmp_path / 'runs'
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'run', str(bad), '--output', str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert f'{bad}: phases[0].desired: must have 5 entries' in proc.stderr
    assert not out.exists()


def test_check_prints_the_scenario_in_si(scenario_path):
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'check', 'paper_static'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert '"update_step": 0.0025' in proc.stdout
