"""The report's figures are drawn from the results passed in: nothing is simulated while drawing."""

import dataclasses

import numpy as np
import pytest
from conftest import REPO

import iocs_sim.batch
import iocs_sim.experiments
from iocs_sim.experiments import CHECK_TICK, ReproduceConfig, Reproduction, experiment_a, experiment_b, experiment_c
from iocs_sim.report_figures import draw_figures, scenario_b_switch

PNG = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def tiny():
    cfg = ReproduceConfig(REPO / 'config', rounds_a=2, rounds_b=1, rounds_c=2, ticks=300, ns_c=(3, 4),
                          nid_offsets_px=(10.0,), c_references=('faithful',), workers=1)
    return Reproduction(cfg, experiment_a(cfg), experiment_b(cfg), experiment_c(cfg))


@pytest.fixture
def no_simulation(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError('a figure simulated')
    monkeypatch.setattr(iocs_sim.batch, 'simulate', forbidden)
    monkeypatch.setattr(iocs_sim.experiments, 'simulate', forbidden)


def test_every_figure_is_drawn_without_simulating(tiny, tmp_path, no_simulation):
    figures = draw_figures(tmp_path, tiny)
    assert [f.file for f in figures] == ['fig_a_trajectories.png', 'fig_a_success.png', 'fig_nid.png',
                                         'fig_b_dynamic.png', 'fig_c_cmae.png', 'fig_c_cmae_aligned.png',
                                         'fig_c_steps.png']
    assert [f.section for f in figures] == ['A', 'A', 'A', 'B', 'C', 'C', 'C']
    for f in figures:
        assert (tmp_path / f.file).read_bytes()[:8] == PNG
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f.file for f in figures)


def test_the_examples_are_recorded_by_the_experiments(tiny):
    assert list(tiny.a.examples) == ['iocs', 'no_iocs', 'iocs_clipped']
    assert list(tiny.b.examples) == ['iocs_clipped']
    for ex in tiny.a.examples.values():
        assert ex.poses.shape == (CHECK_TICK + 1, 4, 3)
        assert ex.description == tiny.a.variants[ex.variant].description
    ex = tiny.b.examples['iocs_clipped']
    assert ex.poses.shape == (ex.scenario.formation.phases[-1].start_tick + CHECK_TICK + 1, 4, 3)


def test_figures_without_examples_or_sweep_are_left_out(tiny, tmp_path, no_simulation):
    bare = dataclasses.replace(tiny, a=dataclasses.replace(tiny.a, examples={}),
                               b=dataclasses.replace(tiny.b, examples={}), c=[])
    assert [f.file for f in draw_figures(tmp_path, bare)] == ['fig_a_success.png', 'fig_nid.png']


def test_the_switch_figure_follows_the_given_poses(tiny, tmp_path):
    """Another (here: frozen) trajectory gives another picture: the figure draws what it is given."""
    ex = tiny.b.examples['iocs_clipped']
    frozen = dataclasses.replace(ex, poses=np.repeat(ex.poses[:1], len(ex.poses), axis=0))
    first = scenario_b_switch(tmp_path, tiny).file
    drawn = (tmp_path / first).read_bytes()
    other = dataclasses.replace(tiny, b=dataclasses.replace(tiny.b, examples={'iocs_clipped': frozen}))
    scenario_b_switch(tmp_path, other)
    assert (tmp_path / first).read_bytes() != drawn
