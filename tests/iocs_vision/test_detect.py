"""Detectors on rendered frames through real OpenCV, against the frames' ground truth."""

import math
import subprocess
import sys

import numpy as np
import pytest

from iocs_vision.calibration import FloorCalibration
from iocs_vision.detect import ArucoDetector, OrbDetector, check_frame, marker_candidates
from iocs_vision.markers import aruco_template, orb_template
from iocs_vision.render import Look, render

ARENA = FloorCalibration.for_arena(640, 480, 0.0025)


def scenes(n, count, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        poses = np.column_stack([rng.uniform(0.15, 1.45, n), rng.uniform(0.15, 1.05, n),
                                 rng.uniform(-math.pi, math.pi, n)])
        gaps = [np.hypot(*(poses[i, :2] - poses[j, :2])) for i in range(n) for j in range(i)]
        if min(gaps) > 0.16:
            out.append(poses)
    return out, rng


def score(detector, templates, look, n=6, count=20, track=False):
    frames, rng = scenes(n, count, seed=3)
    pos, head, found, total = [], [], 0, 0
    for poses in frames:
        frame, truth = render(poses, templates, ARENA, look=look, rng=rng)
        predictions = {i: (truth[i, 0] + 3.0, truth[i, 1] - 3.0) for i in range(n)} if track else None
        hits = detector.detect(frame, predictions)
        for i in range(n):
            total += 1
            if i in hits:
                found += 1
                pos.append(math.hypot(hits[i].u - truth[i, 0], hits[i].v - truth[i, 1]))
                head.append(abs(math.remainder(hits[i].heading - truth[i, 2], 2 * math.pi)))
    return found / total, np.median(pos), np.percentile(head, 50), np.percentile(head, 95)


@pytest.mark.parametrize('side', [40, 30])
@pytest.mark.parametrize('track', [True, False])
def test_orb_finds_six_markers_to_a_pixel(track, side):
    templates = [orb_template(i, side) for i in range(6)]
    rate, pos, head, head95 = score(OrbDetector(templates), templates, Look(noise=4), track=track)
    # Tracking (a window around the predicted pose) and acquisition (windows around blobs, no
    # prediction) both find all six here (bench: 98-100 %); full-frame ORB found only 0.81.
    assert rate >= 0.97
    assert pos <= 1.5 and head <= 0.03 and head95 <= 0.1


def test_touching_markers_are_told_apart_without_predictions():
    # E-puck bodies in contact: 30 px markers 30.5 px apart, in one blob.
    templates = [orb_template(i, 30) for i in range(4)]
    detector = OrbDetector(templates)
    rng = np.random.default_rng(5)
    found = 0
    for _ in range(20):
        centre = rng.uniform([0.3, 0.3], [1.3, 0.9])
        a = rng.uniform(0, 2 * math.pi)
        second = centre + 30.5 * 0.0025 * np.array([math.cos(a), math.sin(a)])
        poses = np.array([[*centre, rng.uniform(-3, 3)], [*second, rng.uniform(-3, 3)],
                          [0.1, 0.1, 0.0], [1.5, 1.1, 2.0]])
        frame, truth = render(poses, templates, ARENA, look=Look(noise=4, gradient=30), rng=rng)
        hits = detector.detect(frame)
        found += sum(1 for i in (0, 1) if i in hits and math.hypot(hits[i].u - truth[i, 0],
                                                                   hits[i].v - truth[i, 1]) < 2.0)
    assert found >= 36  # of 40 (measured 40)


def test_marker_candidates_are_the_markers_not_the_floor():
    templates = [orb_template(i, 30) for i in range(3)]
    poses = np.array([[0.3, 0.3, 0.0], [0.8, 0.9, 1.0], [1.3, 0.5, 2.0]])
    frame, truth = render(poses, templates, ARENA, look=Look(noise=8, gradient=60), rng=np.random.default_rng(2))
    windows = marker_candidates(frame, 30)
    assert len(windows) == 3
    for u, v, _ in truth:
        assert sum(x0 <= u < x1 and y0 <= v < y1 for x0, y0, x1, y1 in windows) == 1
    empty, _ = render(np.full((1, 3), np.nan), templates[:1], ARENA, look=Look(noise=8, gradient=60),
                      rng=np.random.default_rng(2))
    assert marker_candidates(empty, 30) == []


def test_aruco_finds_six_tags_under_noise_and_blur():
    templates = [aruco_template(i, 40) for i in range(6)]
    rate, pos, head, _ = score(ArucoDetector(6), templates, Look(noise=8, blur=5, gradient=60))
    assert rate >= 0.99 and pos <= 1.0 and head <= 0.05


def test_a_marker_out_of_view_is_absent_not_stale():
    templates = [orb_template(i, 40) for i in range(3)]
    detector = OrbDetector(templates)
    poses = np.array([[0.4, 0.4, 0.0], [1.0, 0.8, 1.0], [np.nan, np.nan, np.nan]])
    frame, truth = render(poses, templates, ARENA)
    hits = detector.detect(frame, {2: (500.0, 100.0)})
    assert set(hits) == {0, 1}


def test_bad_frames_are_clear_errors():
    with pytest.raises(ValueError, match='empty'):
        check_frame(np.zeros((0, 0), dtype=np.uint8))
    with pytest.raises(ValueError, match='8-bit'):
        check_frame(np.zeros((10, 10), dtype=np.float32))
    with pytest.raises(ValueError, match='expected 640x480'):
        check_frame(np.zeros((10, 10), dtype=np.uint8), (640, 480))
    with pytest.raises(ValueError, match='empty'):
        check_frame(None)
    assert check_frame(np.zeros((4, 5, 3), dtype=np.uint8)).shape == (4, 5)


def test_markers_command_writes_printable_images(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'iocs_vision.markers', '--agents', '3', '--output', str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [f'agent_{i}_orb.png' for i in range(3)]
    assert not np.array_equal(orb_template(0, 40), orb_template(1, 40))
    assert not np.array_equal(orb_template(0, 40), np.rot90(orb_template(0, 40), 2))


@pytest.mark.parametrize('side', [30, 40])
def test_aruco_tags_are_found_at_every_heading(side):
    # Tags with uneven cells (22 px for 6 cells at side 30) lost tag 0 at axis-aligned headings.
    templates = [aruco_template(i, side) for i in range(4)]
    detector = ArucoDetector(4)
    rng = np.random.default_rng(0)
    for agent in range(4):
        for heading in np.linspace(-math.pi, math.pi, 16, endpoint=False):
            poses = np.full((4, 3), np.nan)
            poses[agent] = (0.8, 0.6, heading)
            frame, truth = render(poses, templates, ARENA, look=Look(noise=4, gradient=30), rng=rng)
            hits = detector.detect(frame)
            assert agent in hits, (agent, heading)
            assert abs(math.remainder(hits[agent].heading - truth[agent, 2], 2 * math.pi)) < 0.05
