"""The photographed frames and the scoring loop that the detector tests and the bench share."""

import copy
import math

import numpy as np
import pytest

from iocs_vision.calibration import undistort_pixels
from iocs_vision.detect import Detection
from iocs_vision.evaluation import (
    CONDITIONS,
    Condition,
    Trial,
    disc_kernel,
    lens,
    motion_kernel,
    photograph,
    place_markers,
    printed_markers,
    score_frames,
    trial_frames,
)
from iocs_vision.markers import main as markers_main

PLAIN = Condition('plain', noise=0.0, light=0.0, scale_jitter=0.0)


def ink_centroid(frame, floor):
    ink = np.clip(floor - frame.astype(float), 0, None)
    ys, xs = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
    return (ink * xs).sum() / ink.sum(), (ink * ys).sum() / ink.sum()


def test_truth_is_where_the_marker_is_drawn():
    # A black print whose back (-x) half is black and front half white: the ink's centroid lies a
    # quarter side behind the centre, along the heading. Pixel-centre convention, to 0.01 px.
    rng = np.random.default_rng(4)
    print_ = np.full((600, 600), 255, dtype=np.uint8)
    print_[:, :300] = 0
    square = np.zeros((600, 600), dtype=np.uint8)
    for _ in range(6):
        side = rng.uniform(20, 60)
        pose = np.array([[rng.uniform(100, 540), rng.uniform(100, 380), rng.uniform(-math.pi, math.pi), side]])
        frame, truth = photograph([square], pose, PLAIN, rng, ink=0.0, paper=255.0)
        floor = float(frame[0, 0])
        assert ink_centroid(frame, floor) == pytest.approx(tuple(truth[0, :2]), abs=0.01)
        floor = copy.deepcopy(rng).uniform(70, 190)  # the plain floor's grey that photograph() will draw
        frame, truth = photograph([print_], pose, PLAIN, rng, ink=0.0, paper=floor)
        u, v = ink_centroid(frame, float(frame[0, 0]))
        a = truth[0, 2]
        assert (u, v) == pytest.approx((truth[0, 0] - side / 4 * math.cos(a), truth[0, 1] + side / 4 * math.sin(a)),
                                       abs=0.02)


def test_a_new_print_where_a_freed_one_was_is_drawn_as_itself():
    # A new array at the memory of one photographed before (as after a test module frees its
    # prints) must not be drawn with the old one's image: both arrays here share one buffer.
    buffer = bytearray(600 * 600)  # a black print
    pose = np.array([[320.0, 240.0, 0.4, 40.0]])
    first = np.frombuffer(buffer, dtype=np.uint8).reshape(600, 600)
    frame, truth = photograph([first], pose, PLAIN, np.random.default_rng(0), ink=0.0, paper=255.0)
    assert ink_centroid(frame, float(frame[0, 0])) == pytest.approx(tuple(truth[0, :2]), abs=0.01)
    for row in range(600):  # now another print there: its front half white
        buffer[600 * row + 300:600 * (row + 1)] = bytes([255]) * 300
    second = np.frombuffer(buffer, dtype=np.uint8).reshape(600, 600)
    floor = copy.deepcopy(rng := np.random.default_rng(1)).uniform(70, 190)
    frame, truth = photograph([second], pose, PLAIN, rng, ink=0.0, paper=floor)
    u, v = ink_centroid(frame, float(frame[0, 0]))
    a = truth[0, 2]
    assert (u, v) == pytest.approx((truth[0, 0] - 10 * math.cos(a), truth[0, 1] + 10 * math.sin(a)), abs=0.02)


def test_blur_kernels_do_not_move_anything():
    for kernel in (motion_kernel(6.0, 0.7), motion_kernel(5.0, 2.0), disc_kernel(2.0), disc_kernel(1.3)):
        ys, xs = np.mgrid[0:kernel.shape[0], 0:kernel.shape[1]]
        centre = (kernel.shape[1] - 1) / 2
        assert kernel.sum() == pytest.approx(1.0)
        assert (kernel * xs).sum() == pytest.approx(centre, abs=1e-5)
        assert (kernel * ys).sum() == pytest.approx(centre, abs=1e-5)
    k = motion_kernel(6.0, 0.0)
    assert np.count_nonzero(k.sum(axis=0) > 1e-6) == 7  # 6 px long (+ the sub-pixel ends)


def test_lens_truth_is_where_the_distorted_frame_shows_the_centre():
    rng = np.random.default_rng(1)
    square = np.zeros((600, 600), dtype=np.uint8)
    condition = Condition('lens', noise=0.0, light=0.0, distortion=-0.25, scale_jitter=0.0)
    matrix, coeffs = lens((640, 480), -0.25)
    poses = np.array([[80.0, 70.0, 0.3, 24.0]])  # near a corner, where the lens moves things most
    frame, truth = photograph([square], poses, condition, rng, ink=0.0, paper=255.0)
    floor = float(frame[240, 320])
    assert undistort_pixels(truth[:, :2], matrix, coeffs) == pytest.approx(poses[:, :2], abs=1e-6)
    assert np.hypot(*(truth[0, :2] - poses[0, :2])) > 5  # the lens did move it
    assert ink_centroid(frame, floor) == pytest.approx(tuple(truth[0, :2]), abs=0.15)


def test_placed_markers_are_inside_and_apart():
    rng = np.random.default_rng(0)
    for side, count in ((20, 6), (120, 4)):
        poses = place_markers(rng, count, side, jitter=0.05)
        reach = poses[:, 3] * math.sqrt(0.5)
        assert np.all(poses[:, 0] - reach >= 0) and np.all(poses[:, 0] + reach <= 639)
        assert np.all(poses[:, 1] - reach >= 0) and np.all(poses[:, 1] + reach <= 479)
        for i in range(count):
            for j in range(i):
                assert math.hypot(*(poses[i, :2] - poses[j, :2])) >= (reach[i] + reach[j])
    with pytest.raises(ValueError, match='cannot place'):
        place_markers(rng, 30, 120)


def test_the_score_sees_bias_wrong_markers_and_wrong_headings(tmp_path):
    assert markers_main(['--agents', '3', '--output', str(tmp_path)]) == 0
    prints = printed_markers(tmp_path, 'orb', 3, 50.0)
    trial = Trial('orb', 40, 3, CONDITIONS['moderate'], count=5)
    frames = list(trial_frames(trial, prints))

    def replay(answer):
        """A detector that answers from each frame's truth (the frames come in order)."""
        truths = iter(t for _, t in frames)
        return lambda frame, predictions: answer(next(truths))

    score = score_frames(replay(lambda truth: {i: Detection(t[0] + 0.21, t[1] - 0.21, t[2], 1.0)
                                               for i, t in enumerate(truth)}), frames, 40)
    assert score.found == 15 and score.found_fraction == 1.0
    bu, bv, _, _ = score.bias()
    assert bu == pytest.approx(0.21) and bv == pytest.approx(-0.21)
    assert score.position_percentiles()[0] == pytest.approx(math.hypot(0.21, 0.21))

    score = score_frames(replay(lambda truth: {0: Detection(*truth[1], 1.0), 1: Detection(*truth[0], 1.0),
                                               2: Detection(*truth[2, :2], truth[2, 2] + 1.6, 1.0)}), frames, 40)
    assert (score.found, score.wrong_marker, score.wrong_heading) == (0, 10, 5)

    score = score_frames(replay(lambda truth: {0: Detection(-100.0, -100.0, 0.0, 1.0)}), frames, 40, track=True)
    assert (score.found, score.spurious, score.markers, score.frames) == (0, 5, 15, 5)


def test_printed_markers_must_carry_their_size(tmp_path):
    assert markers_main(['--agents', '1', '--size-mm', '40', '--output', str(tmp_path)]) == 0
    with pytest.raises(ValueError, match='does not print at 50'):
        printed_markers(tmp_path, 'orb', 1, 50.0)
    assert printed_markers(tmp_path, 'orb', 1, 40.0)[0].shape == (480, 480)


def test_trials_are_reproducible_and_shuffled(tmp_path):
    assert markers_main(['--agents', '2', '--output', str(tmp_path)]) == 0
    prints = printed_markers(tmp_path, 'orb', 2, 50.0)
    trial = Trial('orb', 30, 2, CONDITIONS['texture'], count=3, seed=5)
    first, again = list(trial_frames(trial, prints)), list(trial_frames(trial, prints))
    for (f1, t1), (f2, t2) in zip(first, again, strict=True):
        assert np.array_equal(f1, f2) and np.array_equal(t1, t2)
    assert not np.allclose(first[0][1], first[1][1])  # every frame a new scene: nothing to track
