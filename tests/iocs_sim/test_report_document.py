"""report.md and report.json: the figures given, constants from the scenario, numbers from the results."""

import dataclasses
import json
import math

import pytest
from conftest import REPO

from iocs_sim.claims import paper_claims
from iocs_sim.experiments import ReproduceConfig, Reproduction, experiment_a, experiment_b, experiment_c
from iocs_sim.report_document import report_markdown, write_report
from iocs_sim.report_figures import Figure
from iocs_sim.statistics import SUMMARY_KEYS

TIMINGS = {'A': 1.0, 'B': 1.0, 'C': 1.0, 'figures': 1.0}


@pytest.fixture(scope='module')
def tiny():
    cfg = ReproduceConfig(REPO / 'config', rounds_a=2, rounds_b=1, rounds_c=2, ticks=300, ns_c=(3, 4),
                          nid_offsets_px=(10.0,), c_references=('faithful',), workers=1)
    return Reproduction(cfg, experiment_a(cfg), experiment_b(cfg), experiment_c(cfg))


def embedded(md):
    return [line for line in md.splitlines() if line.startswith('![')]


def test_only_the_figures_given_are_embedded_in_their_sections(tiny):
    md = report_markdown(tiny, paper_claims(tiny), [Figure('b.png', 'B', 'switch'), Figure('c.png', 'C', 'sweep')],
                         TIMINGS, quick=True)
    assert embedded(md) == ['![switch](b.png)', '![sweep](c.png)']
    assert md.index('## B:') < md.index('![switch](b.png)') < md.index('## C:') < md.index('![sweep](c.png)')
    assert embedded(report_markdown(tiny, paper_claims(tiny), [], TIMINGS, quick=True)) == []


def test_constants_in_the_text_come_from_the_scenario(tiny):
    md = report_markdown(tiny, paper_claims(tiny), [], TIMINGS, quick=True)
    assert 'within 6 px' in md and '(0.1288 m/s per wheel, 0.0025 m/px)' in md and 'the 640x480 px field' in md
    sc = tiny.a.scenario
    other = dataclasses.replace(sc, metres_per_pixel=0.005, run=dataclasses.replace(sc.run, convergence_box=0.02),
                                robot=dataclasses.replace(sc.robot, max_wheel_speed=0.2))
    md = report_markdown(dataclasses.replace(tiny, a=dataclasses.replace(tiny.a, scenario=other)),
                         paper_claims(tiny), [], TIMINGS, quick=True)
    assert 'within 4 px' in md and '(0.2 m/s per wheel, 0.005 m/px)' in md and 'the 320x240 px field' in md
    assert '0.0025' not in md and '640x480' not in md


def test_json_holds_the_results_and_the_claims(tiny, tmp_path):
    path = write_report(tmp_path, tiny, [], TIMINGS, quick=False)
    data = json.loads((tmp_path / 'report.json').read_text())
    md = path.read_text()
    assert set(data) == {'config', 'quick', 'timings_s', 'platform', 'A', 'B', 'C', 'claims'}
    assert data['quick'] is False and data['timings_s'] == TIMINGS and data['config']['rounds_a'] == 2
    for name, result in tiny.a.variants.items():
        row = data['A'][name]
        assert row['success_300'] == result.success_300 and row['converged_tick'] == result.converged_tick
        assert tuple(row['position_error_px']) == SUMMARY_KEYS  # old keys median, p90, max, n among them
        for key, value in result.turning_rad.items():
            assert row['turning_rad'][key] == value or (math.isnan(value) and math.isnan(row['turning_rad'][key]))
    assert sorted(data['C']['per_n']) == ['3', '4'] and data['C']['per_n_clipped'] == {}
    assert data['C']['raw'] == json.loads(json.dumps(tiny.c))
    assert data['claims'] == [dataclasses.asdict(c) for c in paper_claims(tiny)]
    for row in data['claims']:
        assert f'| {row["claim"]} | {row["paper"]} | {row["ours"]} | **{row["verdict"]}** |' in md


def test_the_safety_table_goes_into_both_documents_when_it_was_run(tiny, tmp_path):
    from iocs_sim.safety_experiment import SafetyConfig, summarise
    row = {'case': 'n4', 'variant': 'unsafe_clipped', 'description': 'clipped eq. 21, no safety stage',
           'safety': None, 'converged': 1.0, 'inside': 0.25, 'contact_runs': 2, 'deadlocks': 0, 'stalls': 0,
           'steps_median': 1200.0, 'steps_iqr': [1000.0, 1400.0], 'excursion_m': {'p90': 0.5},
           'min_gap_m': {'min': 0.0}, 'turning_rad_median': 7.0, 'heading_error_rad_median': 0.1}
    safety = summarise([row], SafetyConfig(REPO / 'config', rounds=4))
    path = write_report(tmp_path, dataclasses.replace(tiny, safety=safety), [], TIMINGS, quick=True)
    data = json.loads((tmp_path / 'report.json').read_text())
    assert data['safety'] == json.loads(json.dumps(safety))
    md = path.read_text()
    assert md.index('## C:') < md.index('## Safety') < md.index('## Timings')
    assert '| clipped eq. 21, no safety stage | 100.0 % | 25.0 % | 2 | 0 (0) | - | 1200 [1000-1400] | 1.00 |' in md
