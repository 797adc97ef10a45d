"""iocs analyze / compare on real recorded runs, a bag cut short by SIGKILL, and an independent reader."""

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS, processes_mentioning
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from iocs_agent.scenario import load_scenario
from iocs_bringup.analysis import analyze, compare, compare_markdown, scenario_differences
from iocs_bringup.bagread import extract_run, read_bag
from iocs_bringup.cli import format_summary
from iocs_bringup.orchestrator import run


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp('runs')
    first = run(SCENARIOS / 'paper_static.yaml', output_dir=out, progress=lambda _l: None)
    second = run(SCENARIOS / 'paper_static.yaml', ['control.update_step=2.0'], output_dir=out,
                 progress=lambda _l: None)
    assert first.converged and second.converged
    return first, second


def test_analysis_reports_the_orchestrators_convergence_tick(recorded):
    first, _ = recorded
    a = analyze(extract_run(read_bag(first.bag_path)))
    assert a.summary['complete'] and a.summary['scenario'] == 'paper_static'
    assert a.summary['converged_tick'] == first.converged_tick
    assert a.summary['at_convergence']['position_error_m'] == pytest.approx(first.at_convergence['position_error_m'])
    rates = a.summary['topics']
    assert rates['/agent_0/pose']['count'] >= first.converged_tick
    assert a.summary['latency']['pose_to_command_ms']['n'] > 0
    # psi and the intermediate points come from the agents' own states.
    assert a.run.psi.shape == (a.run.num_ticks, 4)
    # The last recorded tick may have its pose but not yet the states (the run stopped in between).
    assert np.nanmax(np.abs(a.run.psi[1:, 1])) > 0.0
    assert np.isfinite(a.run.psi[1:first.converged_tick, 1]).all()


def test_analyze_command_writes_summary_figures_and_animation(recorded, tmp_path):
    first, _ = recorded
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'analyze', first.bag_path, '--output',
                           str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f'converged at tick {first.converged_tick}' in proc.stdout
    for name in ('summary.md', 'summary.json', 'trajectories.png', 'errors.png', 'orientations.png',
                 'animation.gif'):
        assert (tmp_path / name).stat().st_size > 500, name
    assert (tmp_path / 'animation.gif').read_bytes()[:6] == b'GIF89a'
    assert json.loads((tmp_path / 'summary.json').read_text())['converged_tick'] == first.converged_tick


def test_compare_gives_zero_cmae_against_itself(recorded):
    first, second = recorded
    a = analyze(extract_run(read_bag(first.bag_path)))
    b = analyze(extract_run(read_bag(second.bag_path)))
    result = compare([a, a, b])
    rows = result['runs']
    assert rows[0]['cmae_rad_s'] == 0.0 and rows[1]['cmae_time_aligned_rad_s'] == 0.0
    assert rows[2]['cmae_rad_s'] > 0.0 and rows[2]['converged_tick'] == second.converged_tick


def test_compare_labels_each_run_by_what_differs_in_its_recorded_scenario(recorded):
    first, second = recorded
    a = analyze(extract_run(read_bag(first.bag_path)))
    b = analyze(extract_run(read_bag(second.bag_path)))
    rows = compare([a, b])['runs']
    # The override of the second run is in its recorded scenario, and only it differs.
    assert rows[0]['label'] == 'paper_static control.update_step=1.0'
    assert rows[1]['label'] == 'paper_static control.update_step=2.0'
    assert rows[1]['differs'] == {'control.update_step': '2.0'}
    assert compare([a, a])['runs'][0]['label'] == 'paper_static'  # nothing differs: the name alone
    text = compare_markdown(compare([a, b]))
    assert '| paper_static control.update_step=2.0 |' in text


def test_scenario_differences_name_every_differing_key_and_the_seed():
    base = load_scenario(SCENARIOS / 'paper_static.yaml')
    other = load_scenario(SCENARIOS / 'paper_static.yaml', ['initial.seed=7', 'control.iocs=false'])
    assert scenario_differences([base, other, None]) == [
        {'control.iocs': 'true', 'initial.seed': '1'},
        {'control.iocs': 'false', 'initial.seed': '7'},
        {},  # no recorded scenario: nothing to tell, and it makes no other key differ
    ]
    assert scenario_differences([base, base]) == [{}, {}]


def test_analyze_command_takes_several_bags_and_run_directories(recorded):
    first, second = recorded
    run_dir = Path(second.bag_path).parent
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'analyze', first.bag_path, str(run_dir),
                           '--no-animation'], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for result in recorded:
        out = Path(result.bag_path).parent / 'analysis'
        summary = json.loads((out / 'summary.json').read_text())
        assert summary['bag'] == result.bag_path and summary['converged_tick'] == result.converged_tick
        assert (out / 'trajectories.png').is_file()
    assert proc.stdout.count('converged at tick') == 2 and 'analysed 2 of 2 bags' in proc.stdout
    refused = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'analyze', first.bag_path, str(run_dir),
                              '--output', 'x'], capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and '--output takes one bag' in refused.stderr


def test_analyze_reports_a_bad_bag_and_goes_on(recorded, tmp_path):
    first, _ = recorded
    (tmp_path / 'empty').mkdir()
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'analyze', str(tmp_path / 'empty'),
                           first.bag_path, '--no-animation'], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert 'no .mcap file' in proc.stderr and 'analysed 1 of 2 bags' in proc.stdout


def test_run_summary_says_which_tick_is_which(recorded):
    first, _ = recorded
    text = format_summary(first)
    assert f'converged at  tick {first.converged_tick} of the run' in text
    assert f'errors at convergence (tick {first.converged_tick} of the run)' in text
    # A switch at tick 300: the tracker's tick counts from it, the snapshot's from the start of the run.
    dynamic = replace(first, converged_tick=167, phase_ticks={1: 167},
                      at_convergence={**first.at_convergence, 'tick': 467}, ticks=467)
    text = format_summary(dynamic)
    assert 'converged at  tick 167 after the formation switch at tick 300 (tick 467 of the run)' in text
    assert 'errors at convergence (tick 467 of the run)' in text


def test_bag_passes_the_independent_mcap_reader(recorded):
    first, _ = recorded
    mcap = next(Path(first.bag_path).glob('*.mcap'))
    with mcap.open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count > 0
        seen = {}
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(
                topics=['/agent_2/state', '/formation_goal']):
            seen.setdefault(channel.topic, decoded)
    assert seen['/agent_2/state'].agent_id == 2
    assert len(seen['/formation_goal'].phases[0].desired) == 4


def test_bag_cut_by_sigkill_is_analysed_as_far_as_readable(scenario_path, tmp_path, domain_id, spawn):
    proc = subprocess.Popen(
        [sys.executable, '-m', 'iocs_bringup.cli', 'run', str(scenario_path), '--output', str(tmp_path),
         '--domain-id', str(domain_id), '--set', 'run.max_ticks=100000', '--set', 'initial.seed=3',
         '--set', 'control.iocs=false'],  # never converges: the run is still going when the recorder dies
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    spawn.append(proc)
    deadline = time.monotonic() + 60
    for line in proc.stderr:
        if ': tick ' in line and int(line.split(': tick ')[1].split()[0]) > 60:
            break
        assert time.monotonic() < deadline, 'the run did not start'
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    recorder = [pid for pid in processes_mentioning(str(run_dir)) if 'iocs_bringup.recorder' in
                Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='replace')]
    assert len(recorder) == 1
    time.sleep(1.5)
    killed_at = time.monotonic()
    import os
    os.kill(recorder[0], signal.SIGKILL)
    stdout, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and 'recorder exited' in stdout  # the orchestrator noticed and stopped
    assert processes_mentioning(str(run_dir)) == []
    assert time.monotonic() - killed_at < 60
    contents = read_bag(run_dir / 'bag')
    assert not contents.complete and 'incomplete bag' in contents.note
    a = analyze(extract_run(contents))
    assert a.summary['ticks_recorded'] > 60
    assert a.summary['complete_ticks'] >= a.summary['ticks_recorded'] - 60  # about the last second is lost
    cli = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'analyze', str(run_dir / 'bag'), '--no-animation'],
                         capture_output=True, text=True, timeout=300)
    assert cli.returncode == 0 and 'incomplete bag' in cli.stdout, cli.stderr
