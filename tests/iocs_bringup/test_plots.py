"""The figures of a recorded run: what they draw, on bags written like a run's."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS

from iocs_agent.scenario import load_scenario
from iocs_bringup.analysis import analyze, summary_markdown
from iocs_bringup.bagread import extract_run, read_bag
from iocs_bringup.plots import (
    animation,
    errors_figure,
    figures,
    orientations_figure,
    trajectories_figure,
    wrapped_for_plot,
)
from iocs_sim.plotting import pyplot

# The run-like bags of test_bagread.py (tests are imported by path here, not as a package).
_spec = importlib.util.spec_from_file_location('bagread_bags', Path(__file__).with_name('test_bagread.py'))
_bags = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_bags)
TICKS, write_run_bag = _bags.TICKS, _bags.write_run_bag


def analysed(path, **kwargs):
    return analyze(extract_run(read_bag(write_run_bag(path, **kwargs))))


def legend_texts(fig) -> list[str]:
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


def finite_xy(line) -> np.ndarray:
    xy = np.column_stack(line.get_data()).astype(float)
    return xy[np.isfinite(xy).all(axis=1)]


@pytest.fixture(autouse=True)
def close_figures():
    yield
    pyplot().close('all')


def test_camera_run_trajectories_are_the_true_paths_with_the_vision_poses_as_dots(tmp_path):
    a = analysed(tmp_path / 'bag', mode='free', truth=True)
    fig = trajectories_figure(a)
    ax = fig.axes[0]
    lines = {i: [ln for ln in ax.lines if ln.get_color() == f'C{i}'] for i in range(4)}
    solid = [ln for ln in lines[1] if ln.get_linestyle() == '-' and ln.get_marker() in ('None', '', None)]
    dots = [ln for ln in lines[1] if ln.get_marker() == '.']
    assert len(solid) == 1 and len(dots) == 1
    np.testing.assert_allclose(finite_xy(solid[0]), a.run.truth[:, 1, :2])  # the whole true path, no gap
    assert len(finite_xy(dots[0])) == TICKS - 30  # the vision poses, with their gap
    np.testing.assert_allclose(finite_xy(dots[0]), a.run.poses[np.isfinite(a.run.poses[:, 1, 0]), 1, :2])
    texts = legend_texts(fig)
    assert 'true path (simulator)' in texts and 'vision poses (gaps: not seen)' in texts


def test_trajectories_without_truth_are_the_recorded_poses(tmp_path):
    a = analysed(tmp_path / 'bag', mode='lockstep')
    fig = trajectories_figure(a)
    solid = [ln for ln in fig.axes[0].lines if ln.get_color() == 'C0' and ln.get_linestyle() == '-']
    np.testing.assert_allclose(finite_xy(solid[0]), a.run.poses[:, 0, :2])
    texts = legend_texts(fig)
    assert 'path (recorded poses)' in texts and not any('vision' in t for t in texts)
    assert {'start', 'end (last tick recorded)', 'desired', 'intermediate point', 'arena'} <= set(texts)


def converging(scenario_name: str):
    """Poses that close 5 % of the distance to the desired positions of the phase in force each tick."""
    scenario = load_scenario(SCENARIOS / f'{scenario_name}.yaml')
    formation = scenario.formation
    poses = scenario.initial.draw(scenario.num_agents).copy()
    poses[:, 2] = formation.desired_heading
    memo = {}

    def at(k: int) -> np.ndarray:
        while len(memo) <= k:
            poses[:, :2] += 0.05 * (formation.desired_at(len(memo)) - poses[:, :2])
            memo[len(memo)] = poses.copy()
        return memo[k]
    return at


def test_errors_figure_marks_the_formation_switch_and_convergence(tmp_path):
    a = analysed(tmp_path / 'bag', mode='lockstep', ticks=450, scenario_name='paper_dynamic',
                 poses_at=converging('paper_dynamic'))
    s = a.summary
    assert s['converged'] and s['last_phase_start_tick'] == 300
    fig = errors_figure(a)
    texts = legend_texts(fig)
    assert 'formation switch (tick 300)' in texts
    assert f'convergence (tick {s["converged_tick_of_run"]})' in texts
    assert s['converged_tick_of_run'] == 300 + s['converged_tick']
    verticals = [ln.get_xdata()[0] for ln in fig.axes[0].lines if ln.get_xdata()[0] == ln.get_xdata()[-1]
                 and len(ln.get_xdata()) == 2]
    assert verticals == pytest.approx([300 * a.run.dt, s['converged_tick_of_run'] * a.run.dt])
    # The summary says which tick is which.
    text = summary_markdown(a)
    assert (f'at tick {s["converged_tick"]} after the formation switch at tick 300 '
            f'(tick {s["converged_tick_of_run"]} of the run)') in text
    assert f'Errors are at convergence (tick {s["converged_tick_of_run"]} of the run).' in text


def test_orientations_are_wrapped_and_turning_is_unchanged(tmp_path):
    omega = 5.0
    a = analysed(tmp_path / 'bag', mode='lockstep', omega=omega)
    assert np.nanmax(np.abs(a.run.poses[:, 0, 2])) > 10.0  # the heading turned several times (unwrapped in RunData)
    fig = orientations_figure(a)
    body = [ln for ln in fig.axes[0].lines if ln.get_color() == 'C0' and ln.get_linestyle() == '-'][0]
    y = np.asarray(body.get_ydata(), dtype=float)
    assert np.nanmin(y) >= -np.pi and np.nanmax(y) < np.pi + 1e-9
    theta = a.run.poses[:, 0, 2]  # increasing: it crosses pi this many times
    wraps = int(np.floor((theta[-1] + np.pi) / (2 * np.pi)) - np.floor((theta[0] + np.pi) / (2 * np.pi)))
    assert wraps >= 1 and np.isnan(y).sum() == wraps  # broken where it wraps, not drawn across the axes
    assert 'wrapped' in fig.axes[0].get_ylabel()
    # Turning effort comes from the commanded omega, not from the drawn headings.
    assert a.summary['turning_rad'] == pytest.approx([omega * TICKS * a.run.dt] * 4)


def test_wrapped_for_plot_breaks_lines_at_the_wrap():
    angle = np.linspace(0, 4 * np.pi, 41)
    out = wrapped_for_plot(angle)
    finite = out[np.isfinite(out)]
    assert finite.min() >= -np.pi and finite.max() < np.pi
    assert np.all(np.abs(np.diff(out[np.isfinite(out)][:5])) < np.pi)
    assert np.isnan(out).sum() == 2


def test_figures_and_animation_are_written(tmp_path):
    a = analysed(tmp_path / 'bag', mode='free', truth=True)
    names = figures(a, tmp_path)
    assert names == ['trajectories.png', 'errors.png', 'orientations.png']
    for name in names:
        assert (tmp_path / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    gif = animation(a, tmp_path / 'animation.gif', frames=5)
    from PIL import Image
    with Image.open(gif) as im:
        assert im.n_frames == 5
