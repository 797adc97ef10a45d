"""iocs-calibrate: markers on known floor points in a rendered frame of a tilted camera -> floor YAML."""

import cv2
import numpy as np
import pytest

from iocs_vision.calibrate import main, parse_point
from iocs_vision.calibration import FloorCalibration, load_calibration
from iocs_vision.markers import orb_template
from iocs_vision.render import Look, render

# A camera that is not straight above the arena: the arena's corners are a trapezoid in the image.
TILTED = FloorCalibration.from_points([[60, 450], [590, 430], [540, 40], [110, 60]],
                                      [[0.0, 0.0], [1.6, 0.0], [1.6, 1.2], [0.0, 1.2]])
POINTS = {0: (0.15, 0.15), 1: (1.45, 0.15), 2: (1.45, 1.05), 3: (0.15, 1.05), 4: (0.8, 0.6)}


def frame_with_markers(path, agents):
    poses = np.array([[*POINTS[a], 0.4 * a] for a in agents])
    frame, _ = render(poses, [orb_template(a, 40) for a in agents], TILTED, look=Look(noise=3, gradient=30),
                      rng=np.random.default_rng(0))
    cv2.imwrite(str(path), frame)


def test_calibration_from_markers_matches_the_camera(tmp_path, capsys):
    image = tmp_path / 'frame.png'
    frame_with_markers(image, range(5))
    out = tmp_path / 'floor.yaml'
    args = ['--source', str(image), '--output', str(out)]
    for a in range(5):
        args += ['--point', f'{a}={POINTS[a][0]},{POINTS[a][1]}']
    assert main(args) == 0
    assert 'largest reprojection error' in capsys.readouterr().out
    calibration = load_calibration(out)
    # Anywhere on the floor the calibrated camera agrees with the true one to a few millimetres.
    grid = np.array([[x, y] for x in np.linspace(0.1, 1.5, 8) for y in np.linspace(0.1, 1.1, 6)])
    error = np.linalg.norm(calibration.to_world(TILTED.to_pixels(grid)) - grid, axis=1)
    assert error.max() < 0.005


def test_missing_markers_and_bad_points_are_clear_errors(tmp_path, capsys):
    image = tmp_path / 'frame.png'
    frame_with_markers(image, [0, 1, 2])  # marker 3 is not on the floor
    args = ['--source', str(image), '--output', str(tmp_path / 'floor.yaml')]
    for a in range(4):
        args += ['--point', f'{a}={POINTS[a][0]},{POINTS[a][1]}']
    assert main(args) == 2
    assert 'marker(s) [3] found in too few of 1 frames' in capsys.readouterr().err
    assert not (tmp_path / 'floor.yaml').exists()
    assert main(['--source', str(image), '--output', str(tmp_path / 'f.yaml'), '--point', '0=0,0']) == 2
    assert 'at least 4' in capsys.readouterr().err
    with pytest.raises(ValueError, match='AGENT=X,Y'):
        parse_point('0:1,2')
