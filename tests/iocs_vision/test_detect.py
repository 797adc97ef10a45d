"""Detectors on photographed frames of the printed markers, through real OpenCV.

The frames come from ``iocs_vision.evaluation``: the PNGs that ``iocs-markers`` writes, cropped to the
marker square and imaged like a camera would (not the detector's templates), at 20, 40, 80 and 120 px,
random headings, in the conditions of ``evaluation.CONDITIONS``; every frame is a new scene, so this
is acquisition only (no tracking prior). The thresholds are those of issue 13.
"""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from iocs_vision.calibration import FloorCalibration
from iocs_vision.detect import (
    ArucoDetector,
    OrbDetector,
    check_frame,
    keypoint_positions,
    marker_candidates,
)
from iocs_vision.evaluation import CONDITIONS, Score, Trial, photograph, printed_markers, score_frames, trial_frames
from iocs_vision.markers import aruco_template, orb_template
from iocs_vision.markers import main as markers_main
from iocs_vision.render import Look, render

# About 2 min of CPU for the 2048 frames of the acquisition table; on a loaded 2-core machine the
# wall time can be several times that.
pytestmark = pytest.mark.timeout(1800)

ARENA = FloorCalibration.for_arena(640, 480, 0.0025)
SIZES = (20, 40, 80, 120)
FRAMES = 64  # per size and condition: 4 x 8 x 64 = 2048 frames


def agents_for(side):
    return 6 if side <= 80 else 4


@pytest.fixture(scope='module')
def prints(tmp_path_factory):
    out = tmp_path_factory.mktemp('markers')
    for kind in ('orb', 'aruco'):
        assert markers_main(['--agents', '6', '--size-mm', '50', '--kind', kind, '--output', str(out)]) == 0
    return {kind: printed_markers(out, kind, 6, 50.0) for kind in ('orb', 'aruco')}


@pytest.fixture(scope='module')
def acquisition(prints):
    """ORB acquisition scores {(side, condition): Score} over every size and condition."""
    cv2.setNumThreads(1)
    scores = {}
    for side in SIZES:
        detector = OrbDetector(agents_for(side), side)
        for name, condition in CONDITIONS.items():
            trial = Trial('orb', side, agents_for(side), condition, FRAMES, seed=13)
            scores[side, name] = score_frames(detector.detect, trial_frames(trial, prints['orb']), side)
    return scores


@pytest.mark.parametrize('side', SIZES)
def test_orb_acquisition_finds_every_marker_at_moderate_noise(acquisition, side):
    score = acquisition[side, 'moderate']
    assert score.found_fraction >= 0.99, score.summary()


@pytest.mark.parametrize('side', SIZES)
def test_orb_acquisition_under_a_6_px_motion_blur(acquisition, side):
    # At 20 px the streak is 30 % of the marker and spans two of its cells (2.7 px): ORB finds no
    # keypoints, the search without them does (centre near the window's middle, heading and
    # identity from the blurred bank, alignment through the fitted streak and floor).
    score = acquisition[side, 'blur']
    assert score.found_fraction >= 0.95, score.summary()


@pytest.mark.parametrize('side', SIZES)
def test_orb_acquisition_in_every_condition(acquisition, side):
    for name in CONDITIONS:
        least = 0.95 if name == 'blur' else 0.97
        assert acquisition[side, name].found_fraction >= least, (name, acquisition[side, name].summary())


@pytest.mark.parametrize('side', SIZES)
def test_orb_is_sub_pixel_and_unbiased(acquisition, side):
    undistorted = [acquisition[side, name] for name, c in CONDITIONS.items() if not c.distortion]
    score = undistorted[0]
    for other in undistorted[1:]:
        score = score.merge(other)
    p50, _ = score.position_percentiles()
    h50, _ = score.heading_percentiles()
    assert p50 <= 0.5 and h50 <= 0.02, score.summary()
    # Systematic error, in image axes (the old pyramid mapping: -0.21 px) and in the marker's own
    # axes (the old nearest-neighbour cell grid: -0.15 px).
    assert max(abs(b) for b in score.bias()) <= 0.05, score.summary()
    distorted = acquisition[side, 'distortion']  # the marker is curved by the lens: still sub-pixel
    assert distorted.position_percentiles()[0] <= 0.5 and distorted.heading_percentiles()[0] <= 0.02


@pytest.mark.parametrize('side', SIZES)
def test_orb_is_unbiased_in_every_condition(acquisition, side):
    # Each condition on its own, not pooled: a template that leaves out the floor's light that a
    # blur carries into the marker was 0.1 px off along the marker's x at 20 px under the streak.
    for name, condition in CONDITIONS.items():
        if not condition.distortion:
            score = acquisition[side, name]
            assert max(abs(b) for b in score.bias()) <= 0.05, (name, score.summary())


def test_orb_never_reports_a_robot_on_another_robots_marker(acquisition):
    total = Score()
    for score in acquisition.values():
        total = total.merge(score)
    assert total.frames >= 2000
    assert total.wrong_marker == 0 and total.wrong_heading == 0 and total.spurious == 0, total.summary()


def test_small_blurred_markers_on_a_bright_floor_are_found_and_unbiased(prints):
    # A floor as bright as the paper (beyond the conditions): under a 6 px streak its light
    # reaches 6 canonical px into a 20 px marker. Blur models that left it out found 56.8 % here,
    # 0.37 px median error, 0.14 px bias; with the floor fitted 93.8 %, 0.015 px, 0.012 px.
    condition = replace(CONDITIONS['blur'], name='bright floor blur', floor_grey=200.0)
    trial = Trial('orb', 20, 6, condition, 32, seed=23)
    score = score_frames(OrbDetector(6, 20).detect, trial_frames(trial, prints['orb']), 20)
    assert score.found_fraction >= 0.9 and score.wrong_marker == score.wrong_heading == score.spurious == 0, \
        score.summary()
    assert max(abs(b) for b in score.bias()) <= 0.05 and score.position_percentiles()[0] <= 0.1, score.summary()


@pytest.mark.parametrize('side', SIZES)
def test_orb_tracking_finds_every_marker(prints, side):
    detector = OrbDetector(agents_for(side), side)
    for name in ('moderate', 'blur', 'texture'):
        trial = Trial('orb', side, agents_for(side), CONDITIONS[name], 12, seed=17)
        score = score_frames(detector.detect, trial_frames(trial, prints['orb']), side, track=True)
        assert score.found_fraction >= (0.99 if side >= 40 or name != 'blur' else 0.95), (name, score.summary())
        assert score.wrong_marker == 0 and score.spurious == 0


def test_orb_tracking_of_small_blurred_markers_gives_no_wrong_pose(prints):
    # 20 px under defocus and motion blur, tracked: a match through a blur model once put agent 1
    # 13 px off its marker (heading 2.6 rad off, correlation 0.700) in frame 49 of this trial.
    detector = OrbDetector(6, 20)
    for name in ('defocus', 'blur'):
        trial = Trial('orb', 20, 6, CONDITIONS[name], FRAMES, seed=13)
        score = score_frames(detector.detect, trial_frames(trial, prints['orb']), 20, track=True)
        assert score.wrong_marker == 0 and score.wrong_heading == 0 and score.spurious == 0, (name, score.summary())


@pytest.mark.parametrize('side', [40, 80])
def test_aruco_on_printed_tags(prints, side):
    detector = ArucoDetector(6)
    for name in ('moderate', 'blur', 'texture'):
        trial = Trial('aruco', side, 6, CONDITIONS[name], 16, seed=19)
        score = score_frames(detector.detect, trial_frames(trial, prints['aruco']), side)
        # Measured 97.5-100 % found (a few tags missed at 80 px under noise), 0.03-0.17 px median.
        assert score.found_fraction >= 0.95 and score.wrong_marker == 0, (name, score.summary())
        assert score.position_percentiles()[0] <= 0.25 and max(abs(b) for b in score.bias()) <= 0.05


FOREIGN = {'moderate': CONDITIONS['moderate'], 'blur': CONDITIONS['blur'], 'defocus': CONDITIONS['defocus'],
           'bright floor': replace(CONDITIONS['blur'], name='bright floor blur', floor_grey=200.0)}


@pytest.mark.parametrize(('side', 'name'), [(side, name) for side in (20, 30) for name in FOREIGN] + [(40, 'moderate')])
def test_markers_of_robots_not_in_the_fleet_give_no_pose(prints, side, name):
    # Agents 3-5 in view, a detector for agents 0-2: nothing may be reported, in acquisition nor
    # around predictions on the foreign markers. With the blur-model matches counted from 0.75
    # (now 0.9) a fleet robot was put on a foreign marker 18 times in 24 frames at 20 px under
    # blur or defocus and at 30 px under defocus (blurred correlation 0.75-0.81, up to 0.848 seen;
    # a fleet marker's own mostly 0.95-1.0); these 12 frames failed at 20 and 30 px under blur and
    # defocus.
    rng = np.random.default_rng([8, side, len(name)])
    detector = OrbDetector(3, side)
    reported = []
    for frame_index in range(12):
        poses = np.array([[rng.uniform(60, 580), y, rng.uniform(-3, 3), side] for y in (80.0, 240.0, 400.0)])
        frame, truth = photograph(prints['orb'][3:6], poses, FOREIGN[name], rng)
        predictions = {i: (float(truth[i, 0]), float(truth[i, 1])) for i in range(3)}
        for mode, hits in (('acquisition', detector.detect(frame)), ('tracking', detector.detect(frame, predictions))):
            reported += [(frame_index, mode, agent, round(hit.score, 3)) for agent, hit in hits.items()]
    assert reported == []


def test_one_robot_seen_at_two_places_gives_no_pose(prints):
    # A spare print of agent 1 on the table: which one is the robot is unknown, so neither is sent.
    rng = np.random.default_rng(9)
    detector = OrbDetector(3, 40)
    poses = np.array([[150.0, 150.0, 0.4, 40.0], [450.0, 300.0, -2.0, 40.0], [300.0, 400.0, 1.0, 40.0]])
    frame, truth = photograph([prints['orb'][1], prints['orb'][1], prints['orb'][0]], poses, CONDITIONS['moderate'],
                              rng)
    hits = detector.detect(frame)
    assert set(hits) == {0} and detector.dropped['duplicate'] == 1
    assert math.hypot(hits[0].u - truth[2, 0], hits[0].v - truth[2, 1]) < 0.5
    aruco = ArucoDetector(3)
    frame, _ = photograph([prints['aruco'][1], prints['aruco'][1], prints['aruco'][0]], poses,
                          CONDITIONS['moderate'], rng)
    assert set(aruco.detect(frame)) == {0} and aruco.dropped['duplicate'] == 2


def test_a_marker_turned_by_a_quarter_is_reported_with_its_heading(prints):
    # The square outline fits at four headings: the identity bank picks the one the pattern has.
    rng = np.random.default_rng(10)
    detector = OrbDetector(2, 40)
    for heading in np.linspace(-math.pi, math.pi, 13):
        poses = np.array([[200.0, 240.0, heading, 40.0], [440.0, 240.0, heading + math.pi / 2, 40.0]])
        frame, truth = photograph(prints['orb'][:2], poses, CONDITIONS['moderate'], rng)
        hits = detector.detect(frame)
        for i in (0, 1):
            assert abs(math.remainder(hits[i].heading - truth[i, 2], 2 * math.pi)) < 0.02


def test_keypoints_of_pyramid_levels_are_mapped_with_the_half_pixel():
    # A keypoint of level L equals the level-0 keypoint of the image resized as ORB resizes it.
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.uniform(0, 255, (150, 173)).astype(np.float32), (0, 0), 2)
    image = np.clip(image * 3 - 255, 0, 255).astype(np.uint8)
    orb = cv2.ORB_create(nfeatures=3000, scaleFactor=1.2, nlevels=3, edgeThreshold=9, patchSize=9, fastThreshold=5)
    keypoints = orb.detect(image, None)
    mapped = keypoint_positions(keypoints, (173, 150), 1.2)
    single = cv2.ORB_create(nfeatures=3000, nlevels=1, edgeThreshold=9, patchSize=9, fastThreshold=5)
    for level in (1, 2):
        size = (round(173 / 1.2 ** level), round(150 / 1.2 ** level))
        level_image = image
        for step in range(1, level + 1):
            level_image = cv2.resize(level_image, (round(173 / 1.2 ** step), round(150 / 1.2 ** step)),
                                     interpolation=cv2.INTER_LINEAR_EXACT)
        own = np.array([k.pt for k in single.detect(level_image, None)])
        ours = mapped[[k.octave == level for k in keypoints]]
        # The same points mapped to the full image: x0 = (x_L + 0.5) W / W_L - 0.5.
        expected = (own + 0.5) * np.array([173 / size[0], 150 / size[1]]) - 0.5
        distance = np.min(np.linalg.norm(ours[:, None] - expected[None], axis=2), axis=1)
        assert len(ours) > 20 and np.median(distance) < 1e-3
        naive = np.array([k.pt for k in keypoints if k.octave == level])
        assert np.median(np.min(np.linalg.norm(naive[:, None] - expected[None], axis=2), axis=1)) > 0.1


def test_the_rendered_camera_frames_still_work():
    # The simulation loop's frames (iocs_vision.render: templates warped bilinearly), 30 px markers.
    templates = [orb_template(i, 30) for i in range(6)]
    detector = OrbDetector(6, 30)
    rng = np.random.default_rng(3)
    found, total = 0, 0
    for _ in range(20):
        poses = np.column_stack([rng.uniform(0.15, 1.45, 6), rng.uniform(0.15, 1.05, 6), rng.uniform(-3, 3, 6)])
        if min(np.hypot(*(poses[i, :2] - poses[j, :2])) for i in range(6) for j in range(i)) < 0.12:
            continue
        frame, truth = render(poses, templates, ARENA, look=Look(noise=4, gradient=30), rng=rng)
        hits = detector.detect(frame)
        total += 6
        found += sum(1 for i, h in hits.items() if math.hypot(h.u - truth[i, 0], h.v - truth[i, 1]) < 1.0)
    assert found >= 0.99 * total


def test_touching_markers_are_told_apart_without_predictions():
    # E-puck bodies in contact: 30 px markers 30.5 px apart, in one blob.
    templates = [orb_template(i, 30) for i in range(4)]
    detector = OrbDetector(4, 30)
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
    assert found >= 36  # of 40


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


def test_a_marker_out_of_view_is_absent_not_stale():
    templates = [orb_template(i, 40) for i in range(3)]
    detector = OrbDetector(3, 40)
    poses = np.array([[0.4, 0.4, 0.0], [1.0, 0.8, 1.0], [np.nan, np.nan, np.nan]])
    frame, truth = render(poses, templates, ARENA)
    hits = detector.detect(frame, {2: (500.0, 100.0)})
    assert set(hits) == {0, 1}


def test_bad_frames_and_settings_are_clear_errors():
    with pytest.raises(ValueError, match='empty'):
        check_frame(np.zeros((0, 0), dtype=np.uint8))
    with pytest.raises(ValueError, match='8-bit'):
        check_frame(np.zeros((10, 10), dtype=np.float32))
    with pytest.raises(ValueError, match='expected 640x480'):
        check_frame(np.zeros((10, 10), dtype=np.uint8), (640, 480))
    with pytest.raises(ValueError, match='empty'):
        check_frame(None)
    assert check_frame(np.zeros((4, 5, 3), dtype=np.uint8)).shape == (4, 5)
    with pytest.raises(ValueError, match='at least 12 px'):
        OrbDetector(3, 8)
    with pytest.raises(ValueError, match='at least one agent'):
        OrbDetector(0, 40)


@pytest.mark.parametrize('side', [30, 40])
def test_aruco_tags_are_found_at_every_heading(side):
    # Rendered-camera tags (iocs_vision.render) of 30 and 40 px at 16 headings each.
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
