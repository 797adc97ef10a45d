import math

import numpy as np
import pytest
import yaml

from iocs_vision.calibration import (
    CalibrationError,
    FloorCalibration,
    distort_pixels,
    load_calibration,
    undistort_pixels,
)

ARENA = FloorCalibration.for_arena(640, 480, 0.0025)


def test_arena_camera_has_y_up_and_metres():
    assert ARENA.to_world([[0.0, 480.0]]) == pytest.approx(np.array([[0.0, 0.0]]))
    assert ARENA.to_world([[640.0, 0.0]]) == pytest.approx(np.array([[1.6, 1.2]]))


def test_round_trip_of_points_and_poses():
    world = np.array([[0.3, 0.2], [1.1, 0.9], [0.8, 0.6]])
    assert ARENA.to_world(ARENA.to_pixels(world)) == pytest.approx(world)
    for yaw in (0.0, 0.7, -2.5, math.pi / 2):
        u, v, a = ARENA.pose_to_pixels([0.5, 0.4, yaw])
        assert ARENA.pose_to_world(u, v, a) == pytest.approx([0.5, 0.4, yaw], abs=1e-9)
    # Counter-clockwise in the world is counter-clockwise as seen in the image (y flipped back).
    assert ARENA.pose_to_pixels([0.5, 0.4, math.pi / 2])[2] == pytest.approx(math.pi / 2)


def test_homography_from_surveyed_points_equals_the_ideal_camera():
    pixels = [[0, 480], [640, 480], [640, 0], [0, 0], [320, 240]]
    world = [[0, 0], [1.6, 0], [1.6, 1.2], [0, 1.2], [0.8, 0.6]]
    cal = FloorCalibration.from_points(pixels, world)
    assert cal.homography / cal.homography[2, 2] == pytest.approx(ARENA.homography, abs=1e-6)  # float32 inside OpenCV


def test_marker_height_correction():
    # Camera 2 m above (0.8, 0.6); a marker 5 cm up at 1 m from the foot appears 2.56 % farther out.
    cal = FloorCalibration(ARENA.homography, camera_height=2.0, camera_foot=(0.8, 0.6), marker_height=0.05)
    seen = ARENA.to_world(cal.to_pixels([[1.8, 0.6]]))
    assert seen[0, 0] - 0.8 == pytest.approx(1.0 * 2.0 / 1.95)
    assert cal.to_world(cal.to_pixels([[1.8, 0.6]])) == pytest.approx(np.array([[1.8, 0.6]]))


def test_bad_calibrations(tmp_path):
    with pytest.raises(CalibrationError, match='at least 4'):
        FloorCalibration.from_points([[0, 0]] * 3, [[0, 0]] * 3)
    with pytest.raises(CalibrationError, match='invertible'):
        FloorCalibration(np.zeros((3, 3)))
    path = tmp_path / 'cal.yaml'
    path.write_text('pixels: [[0, 0], [1, 0], [1, 1], [0, 1]]\nworld: [[0, 0], [1, 0], [1, 1], [0, 1]]\nzoom: 2\n')
    with pytest.raises(CalibrationError, match='zoom: unknown key'):
        load_calibration(path)
    path.write_text('pixels: [[0, 0], [1, 0], [1, 1], [0, 1]]\nworld: [[0, 0], [1, 0], [1, 1], [0, 1]]\n')
    assert load_calibration(path).to_world([[0.5, 0.5]]) == pytest.approx(np.array([[0.5, 0.5]]))


def test_view_with_a_margin_keeps_the_box_in_the_image():
    cal = FloorCalibration.for_view((-0.1, -0.1), (1.7, 1.3), 640, 480)
    corners = cal.to_pixels(np.array([[-0.1, -0.1], [1.7, 1.3]]))
    assert np.all(corners >= -1e-6) and np.all(corners[:, 0] <= 640 + 1e-6) and np.all(corners[:, 1] <= 480 + 1e-6)
    assert cal.to_world(cal.to_pixels(np.array([[0.3, 0.4]]))) == pytest.approx(np.array([[0.3, 0.4]]))
    assert cal.pose_to_pixels([0.8, 0.6, 0.0])[:2] == pytest.approx((320.0, 240.0))


LENS = (np.array([[576.0, 0.0, 322.5], [0.0, 576.0, 237.5], [0.0, 0.0, 1.0]]),
        np.array([-0.25, 0.06, -0.001, 0.0005, 0.0]))


def test_lens_distortion_round_trip():
    matrix, coeffs = LENS
    grid = np.array([[u, v] for u in np.linspace(0, 639, 9) for v in np.linspace(0, 479, 7)])
    ideal = undistort_pixels(grid, matrix, coeffs)
    assert distort_pixels(ideal, matrix, coeffs) == pytest.approx(grid, abs=1e-6)
    assert np.abs(ideal - grid).max() > 20  # a webcam-like barrel lens moves the corners a lot


def test_floor_calibration_through_a_lens():
    # Surveyed pixels are read off the distorted image; the homography holds for undistorted ones.
    matrix, coeffs = LENS
    world = np.array([[0.0, 0.0], [1.6, 0.0], [1.6, 1.2], [0.0, 1.2], [0.8, 0.6], [0.4, 0.9]])
    seen = distort_pixels(ARENA.to_pixels(world), matrix, coeffs)
    cal = FloorCalibration.from_points(seen, world, camera_matrix=matrix, distortion=coeffs, image_size=(640, 480))
    grid = np.array([[x, y] for x in np.linspace(0.1, 1.5, 6) for y in np.linspace(0.1, 1.1, 5)])
    assert cal.to_world(distort_pixels(ARENA.to_pixels(grid), matrix, coeffs)) == pytest.approx(grid, abs=1e-6)
    assert cal.to_pixels(grid) == pytest.approx(distort_pixels(ARENA.to_pixels(grid), matrix, coeffs), abs=1e-3)
    u, v, a = cal.pose_to_pixels([0.2, 1.1, 0.7])
    assert cal.pose_to_world(u, v, a) == pytest.approx([0.2, 1.1, 0.7], abs=1e-5)
    # The same pixels without the lens are centimetres off near the corners.
    plain = FloorCalibration.from_points(seen, world)
    assert np.abs(plain.to_world(distort_pixels(ARENA.to_pixels(grid), matrix, coeffs)) - grid).max() > 0.01


def test_lens_in_a_calibration_file(tmp_path):
    matrix, coeffs = LENS
    world = [[0, 0], [1.6, 0], [1.6, 1.2], [0, 1.2]]
    seen = distort_pixels(ARENA.to_pixels(np.array(world, float)), matrix, coeffs)
    path = tmp_path / 'floor.yaml'
    path.write_text(yaml.safe_dump({'pixels': seen.tolist(), 'world': world, 'camera_matrix': matrix.tolist(),
                                    'distortion': coeffs.tolist(), 'image_size': [640, 480]}))
    cal = load_calibration(path)
    assert cal.image_size == (640, 480)
    assert cal.to_world(seen) == pytest.approx(np.array(world, float), abs=1e-6)
    for extra, message in (({'camera_matrix': None}, 'go together'),
                           ({'distortion': [0.1, 0.2]}, 'distortion must be'),
                           ({'camera_matrix': [[1, 0], [0, 1]]}, 'camera_matrix must be'),
                           ({'image_size': [640.5, 480]}, 'image_size must be')):
        data = {'pixels': seen.tolist(), 'world': world, 'camera_matrix': matrix.tolist(),
                'distortion': coeffs.tolist(), **extra}
        path.write_text(yaml.safe_dump({k: v for k, v in data.items() if v is not None}))
        with pytest.raises(CalibrationError, match=message):
            load_calibration(path)
