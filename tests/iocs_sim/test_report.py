"""`iocs reproduce --quick` end to end: report, JSON and figures from the same numbers."""

import json
import subprocess
import sys

import pytest
from conftest import REPO

from iocs_sim.experiments import ReproduceConfig, progress_steps

FIGURES = ('fig_a_trajectories.png', 'fig_a_success.png', 'fig_nid.png', 'fig_b_dynamic.png', 'fig_c_cmae.png',
           'fig_c_cmae_aligned.png', 'fig_c_steps.png')


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp('reproduce')
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'reproduce', '--quick', '--output', str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out, proc


@pytest.fixture(scope='module')
def report(run):
    return run[0]


def test_report_figures_and_json_are_written(report):
    for name in ('report.md', 'report.json', *FIGURES):
        path = report / name
        assert path.is_file() and path.stat().st_size > 1000, name
        if name.endswith('.png'):
            assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    md = (report / 'report.md').read_text()
    assert [line.split('(')[-1].rstrip(')') for line in md.splitlines() if line.startswith('![')] == list(FIGURES)


def test_the_progress_bar_ends_at_its_total(run):
    total = sum(progress_steps(ReproduceConfig(REPO / 'config').quick()).values()) + 1  # + the figures
    assert f'{total}/{total} [' in run[1].stderr
    assert f'{total + 1}/' not in run[1].stderr


def test_claims_table_comes_from_the_numbers(report):
    data = json.loads((report / 'report.json').read_text())
    md = (report / 'report.md').read_text()
    claims = data['claims']
    assert len(claims) >= 8
    for row in claims:
        assert row['verdict'] in ('agrees', 'disagrees', 'partly')
        assert f'**{row["verdict"]}**' in md and row['claim'] in md
    a = data['A']
    assert a['no_iocs']['success_ever'] == 0.0
    assert a['iocs']['success_300'] >= 0.9
    without = next(r for r in claims if r['claim'].startswith('Without IOCS'))
    assert without['verdict'] == 'agrees'
    assert f'{100 * a["iocs"]["success_300"]:.0f} % by tick 300' in md
    assert data['config']['seed_a'] == 1 and data['quick'] is True


def test_sweep_holds_every_lambda_for_every_n(report):
    data = json.loads((report / 'report.json').read_text())
    per_n = data['C']['per_n']
    assert sorted(per_n) == ['3', '4', '5', '6']
    for row in per_n.values():
        assert len(row['steps_median']) == 8
        assert row['cmae_median'][0] == 0.0  # lambda = 0.25 against itself


def test_safety_section_comes_from_the_json(report):
    data = json.loads((report / 'report.json').read_text())
    md = (report / 'report.md').read_text()
    safety = data['safety']
    assert sorted(safety['cases']) == ['n4', 'paper_a']
    assert safety['config']['rounds'] == ReproduceConfig(REPO / 'config').quick().rounds_safety
    assert '## Safety' in md and md.index('## Safety') < md.index('## Timings')
    for case in safety['cases'].values():
        assert f'### {case["title"]}' in md
        for row in case['rows']:
            assert f'| {row["description"]} | {100 * row["converged"]:.1f} % | {100 * row["inside"]:.1f} % |' in md
            if row['safety'] is not None:
                assert row['contact_runs'] == 0
