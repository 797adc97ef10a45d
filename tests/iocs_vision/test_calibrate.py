"""iocs-calibrate: the lens from rendered chessboard views, the floor from markers on known points
(in frames of a tilted camera through that lens), both written as YAML the vision node loads."""

import math

import cv2
import numpy as np
import pytest

from iocs_vision.calibrate import calibrate, load_lens, main, parse_pattern, parse_point
from iocs_vision.calibration import FloorCalibration, distort_pixels, load_calibration, undistort_pixels
from iocs_vision.evaluation import Condition, chessboard_photo, lens, photograph, printed_markers
from iocs_vision.markers import main as markers_main

SIZE = (640, 480)
MATRIX, COEFFS = lens(SIZE, -0.25)  # the rendered webcam's lens (evaluation.lens)
# A camera that is not straight above the arena: the arena's corners are a trapezoid in the ideal image.
TILTED = FloorCalibration.from_points([[60, 450], [590, 430], [540, 40], [110, 60]],
                                      [[0.0, 0.0], [1.6, 0.0], [1.6, 1.2], [0.0, 1.2]])
POINTS = {0: (0.15, 0.15), 1: (1.45, 0.15), 2: (1.45, 1.05), 3: (0.15, 1.05), 4: (0.8, 0.6), 5: (0.5, 0.35)}
GRID = np.array([[x, y] for x in np.linspace(0.1, 1.5, 8) for y in np.linspace(0.1, 1.1, 6)])


@pytest.fixture(scope='module')
def prints(tmp_path_factory):
    out = tmp_path_factory.mktemp('markers')
    assert markers_main(['--agents', '6', '--output', str(out)]) == 0
    return printed_markers(out, 'orb', 6, 50.0)


def floor_frame(path, prints, agents, distortion=-0.25):
    """Markers of ``agents`` lying on their POINTS, seen by TILTED through the lens."""
    poses = np.array([[*TILTED.to_pixels(np.array(POINTS[a])), 0.4 * a, 40.0] for a in agents])
    condition = Condition('calibration', noise=3.0, light=0.2, distortion=distortion, scale_jitter=0.0)
    frame, _ = photograph([prints[a] for a in agents], poses, condition, np.random.default_rng(0))
    cv2.imwrite(str(path), frame)


@pytest.fixture(scope='module')
def lens_file(tmp_path_factory):
    """iocs-calibrate --chessboard on 24 rendered views of a 9x6 board through the lens."""
    views = tmp_path_factory.mktemp('views')
    rng = np.random.default_rng(0)
    for i in range(24):
        rvec = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4)])
        # squares of 1 unit, 12-17 units away: the board spans a third to a half of the image
        tvec = np.array([rng.uniform(-7.2, -0.8), rng.uniform(-4.8, -0.2), rng.uniform(12.0, 17.0)])
        cv2.imwrite(str(views / f'view_{i:02d}.png'), chessboard_photo((9, 6), rvec, tvec, MATRIX, COEFFS, SIZE, rng))
    cv2.imwrite(str(views / 'view_99_empty.png'), np.full(SIZE[::-1], 120, np.uint8))  # no board: skipped
    out = views.parent / 'lens.yaml'
    assert main(['--source', str(views), '--chessboard', '9x6', '--square-mm', '25', '--output', str(out),
                 '--frames', '100']) == 0
    return out


def test_lens_from_chessboard_views(lens_file, capsys):
    fitted = load_lens(lens_file)
    assert fitted.image_size == SIZE and fitted.views >= 16
    assert fitted.rms_px < 0.2 and fitted.held_out_px < 0.3
    # Where the true lens puts ideal points, the fitted one puts them too (to a homography, which
    # the floor calibration absorbs: compare through one).
    ideal = np.array([[u, v] for u in np.linspace(20, 620, 9) for v in np.linspace(20, 460, 7)])
    seen = distort_pixels(ideal, MATRIX, COEFFS)
    back = undistort_pixels(seen, fitted.camera_matrix, fitted.distortion)
    homography, _ = cv2.findHomography(back, ideal, 0)
    residual = np.linalg.norm(cv2.perspectiveTransform(back.reshape(-1, 1, 2), homography).reshape(-1, 2) - ideal,
                              axis=1)
    assert np.median(residual) < 0.15 and residual.max() < 1.0  # the last 20 px of the corners: beyond the boards


def test_floor_through_the_lens_matches_the_camera(tmp_path, prints, lens_file, capsys):
    image = tmp_path / 'floor.png'
    floor_frame(image, prints, range(6))
    out = tmp_path / 'floor.yaml'
    points = [arg for a in range(6) for arg in ('--point', f'{a}={POINTS[a][0]},{POINTS[a][1]}')]
    assert main(['--source', str(image), '--output', str(out), '--lens', str(lens_file), *points]) == 0
    printed = capsys.readouterr().out
    assert '6 points, leave-one-out error' in printed
    loo_mm = float(printed.split('leave-one-out error ')[1].split(' mm')[0])
    assert loo_mm < 3.0
    calibration = load_calibration(out)
    assert calibration.image_size == SIZE and calibration.camera_matrix is not None
    # Anywhere on the floor the calibrated camera agrees with the true one to a few millimetres.
    seen = distort_pixels(TILTED.to_pixels(GRID), MATRIX, COEFFS)
    error = np.linalg.norm(calibration.to_world(seen) - GRID, axis=1)
    assert error.max() < 0.004
    # Without the lens the same markers give a floor that is centimetres off.
    out_plain = tmp_path / 'plain.yaml'
    assert main(['--source', str(image), '--output', str(out_plain), *points]) == 0
    plain = load_calibration(out_plain)
    assert np.linalg.norm(plain.to_world(seen) - GRID, axis=1).max() > 5 * error.max()
    # Headings through the lens: a marker's world yaw back from its image heading.
    for yaw in (0.3, 2.0, -1.2):
        u, v, a = calibration.pose_to_pixels([0.3, 0.2, yaw])
        assert calibration.pose_to_world(u, v, a)[2] == pytest.approx(yaw, abs=1e-4)


def test_four_points_have_no_measurable_error(tmp_path, prints, capsys):
    image = tmp_path / 'frame.png'
    floor_frame(image, prints, range(4), distortion=0.0)
    args = ['--source', str(image), '--output', str(tmp_path / 'floor.yaml')]
    for a in range(4):
        args += ['--point', f'{a}={POINTS[a][0]},{POINTS[a][1]}']
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert 'fit a floor homography exactly' in printed and 'add a fifth point' in printed
    assert '0.0 mm' not in printed


def test_the_leave_one_out_error_sees_a_wrong_point():
    pixels = {a: TILTED.to_pixels(np.array(p)) for a, p in POINTS.items()}
    good = calibrate(pixels, POINTS)
    assert good.leave_one_out < 1e-4 and good.residual < 1e-4
    wrong = dict(POINTS)
    wrong[4] = (0.85, 0.6)  # measured 5 cm off
    fit = calibrate(pixels, wrong)
    assert fit.leave_one_out > 0.02
    assert calibrate({a: pixels[a] for a in range(4)}, {a: POINTS[a] for a in range(4)}).leave_one_out is None


def test_missing_markers_and_bad_arguments_are_clear_errors(tmp_path, prints, capsys):
    image = tmp_path / 'frame.png'
    floor_frame(image, prints, [0, 1, 2], distortion=0.0)  # marker 3 is not on the floor
    args = ['--source', str(image), '--output', str(tmp_path / 'floor.yaml')]
    for a in range(4):
        args += ['--point', f'{a}={POINTS[a][0]},{POINTS[a][1]}']
    assert main(args) == 2
    assert 'marker(s) [3] found in too few of 1 frames' in capsys.readouterr().err
    assert not (tmp_path / 'floor.yaml').exists()
    assert main(['--source', str(image), '--output', str(tmp_path / 'f.yaml'), '--point', '0=0,0']) == 2
    assert 'at least 4' in capsys.readouterr().err
    assert main(['--source', str(image), '--output', str(tmp_path / 'l.yaml'), '--chessboard', '9x6']) == 2
    assert 'at least 6 chessboard views' in capsys.readouterr().err
    assert main(['--source', str(tmp_path / 'nothing'), '--output', str(tmp_path / 'l.yaml'),
                 '--chessboard', '9x6']) == 2
    assert 'cannot open' in capsys.readouterr().err
    (tmp_path / 'bad.yaml').write_text('camera_matrix: 3\n')
    assert main(args[:4] + ['--lens', str(tmp_path / 'bad.yaml')] + args[4:]) == 2
    assert 'not a lens file' in capsys.readouterr().err
    with pytest.raises(ValueError, match='AGENT=X,Y'):
        parse_point('0:1,2')
    with pytest.raises(ValueError, match='9x6'):
        parse_pattern('9by6')
    assert parse_pattern('9x6') == (9, 6) and math.isfinite(parse_point('3=1.5,-2')[1][1])
