"""Camera calibration: ``iocs-calibrate``, the lens (intrinsics) and the floor.

1. The lens, once per camera and resolution (skip it for a lens without visible distortion):
   print a chessboard, show it to the camera at 15-30 different places and tilts covering the whole
   image (a video, a camera index, or a folder of images), and run::

       iocs-calibrate --source 0 --chessboard 9x6 --square-mm 25 --output config/camera/lens.yaml

   ``9x6`` counts the inner corners. It fits OpenCV's camera matrix and distortion
   (``cv2.calibrateCamera``) and prints the reprojection error of views that were left out of the
   fit (5-fold cross-validation): that, not the fit's own error, says how well the lens is known.

2. The floor, each time the camera moves: put five or more markers (those of agents 0, 1, ... as
   printed by ``iocs-markers``) flat on floor points whose world coordinates you know, spread
   over the arena (its corners and centre), and run::

       iocs-calibrate --source 0 --marker-size-px 40 --lens config/camera/lens.yaml \\
           --point 0=0,0 --point 1=1.6,0 --point 2=1.6,1.2 --point 3=0,1.2 --point 4=0.8,0.6 \\
           --output config/camera/floor.yaml

   It finds the markers in ``--frames`` frames, averages their pixel centres, fits the floor
   homography (on undistorted pixels when ``--lens`` is given) and writes the YAML that
   :func:`iocs_vision.calibration.load_calibration` reads, with the lens in it. It prints the
   leave-one-out error: each point predicted by the homography of the others. Four points always
   fit exactly (a homography has 8 degrees of freedom), so with four there is no error to report.

Markers lying on the floor are at height 0; the robots' ``marker_height`` is a separate key.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from iocs_vision.calibration import CalibrationError, FloorCalibration
from iocs_vision.detect import ArucoDetector, OrbDetector, check_frame

FloatArray = NDArray[np.float64]
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff')


def marker_pixels(frames: Iterable[NDArray[np.uint8]], detector: object, agents: Iterable[int],
                  min_fraction: float = 0.5) -> dict[int, FloatArray]:
    """Mean pixel centre (u, v) of each of ``agents`` over the frames in which it was found.

    Raises CalibrationError naming the markers found in fewer than ``min_fraction`` of the frames.
    """
    wanted = sorted(set(agents))
    seen: dict[int, list[tuple[float, float]]] = {a: [] for a in wanted}
    count = 0
    for frame in frames:
        count += 1
        for agent, hit in detector.detect(check_frame(frame)).items():  # type: ignore[attr-defined]
            if agent in seen:
                seen[agent].append((hit.u, hit.v))
    if count == 0:
        raise CalibrationError('no frames to calibrate from')
    missing = [a for a in wanted if len(seen[a]) < min_fraction * count]
    if missing:
        raise CalibrationError(f'marker(s) {missing} found in too few of {count} frames: '
                               f'{ {a: len(seen[a]) for a in missing} }')
    return {a: np.mean(np.array(seen[a]), axis=0) for a in wanted}


@dataclass(frozen=True)
class Lens:
    """Camera intrinsics: OpenCV camera matrix and distortion coefficients for ``image_size``."""

    camera_matrix: FloatArray
    distortion: FloatArray
    image_size: tuple[int, int]
    rms_px: float = float('nan')  # reprojection error of the fit's own views
    held_out_px: float = float('nan')  # reprojection error of views left out of the fit (cross-validated)
    views: int = 0


@dataclass(frozen=True)
class FloorFit:
    """A floor calibration and how well it is known."""

    calibration: FloorCalibration
    residual: float  # largest distance of a surveyed point from where its pixel maps [m]
    leave_one_out: float | None  # largest error predicting a point from the others [m]; None with 4


def calibrate(pixels: Mapping[int, FloatArray], world: Mapping[int, tuple[float, float]],
              lens: Lens | None = None) -> FloorFit:
    """The floor calibration of marker pixels (as seen, distorted) and their world points [m]."""
    agents = sorted(world)
    if len(agents) < 4:
        raise CalibrationError(f'need at least 4 floor points, got {len(agents)}')
    px = np.array([pixels[a] for a in agents], dtype=float)
    wd = np.array([world[a] for a in agents], dtype=float)
    intrinsics = {} if lens is None else {'camera_matrix': lens.camera_matrix, 'distortion': lens.distortion,
                                          'image_size': lens.image_size}
    cal = FloorCalibration.from_points(px, wd, **intrinsics)
    residual = float(np.max(np.linalg.norm(cal.to_world(px) - wd, axis=1)))
    loo = None
    if len(agents) > 4:
        errors = []
        for i in range(len(agents)):
            rest = np.arange(len(agents)) != i
            try:
                others = FloorCalibration.from_points(px[rest], wd[rest], **intrinsics)
            except CalibrationError:
                errors.append(float('inf'))
                continue
            errors.append(float(np.linalg.norm(others.to_world(px[i]) - wd[i])))
        loo = max(errors)
    return FloorFit(cal, residual, loo)


def calibration_yaml(pixels: Mapping[int, FloatArray], world: Mapping[int, tuple[float, float]],
                     lens: Lens | None = None) -> str:
    """The calibration file text (load_calibration's format) for these points and lens."""
    agents = sorted(world)
    data: dict[str, object] = {'pixels': [[round(float(c), 3) for c in pixels[a]] for a in agents],
                               'world': [[float(c) for c in world[a]] for a in agents]}
    if lens is not None:
        data.update(_lens_data(lens))
    header = ('# Floor calibration written by iocs-calibrate: marker pixels (as seen) and their floor points [m].\n'
              '# Add camera_height, camera_foot and marker_height for the marker-height correction.\n')
    return header + yaml.safe_dump(data, default_flow_style=None, sort_keys=False)


def _lens_data(lens: Lens) -> dict[str, object]:
    return {'camera_matrix': [[float(c) for c in row] for row in lens.camera_matrix],
            'distortion': [float(c) for c in lens.distortion.ravel()],
            'image_size': [int(lens.image_size[0]), int(lens.image_size[1])]}


def lens_yaml(lens: Lens) -> str:
    header = (f'# Lens calibration written by iocs-calibrate from {lens.views} chessboard views: reprojection error\n'
              f'# {lens.rms_px:.3f} px in the fit, {lens.held_out_px:.3f} px on views left out of it.\n')
    return header + yaml.safe_dump({**_lens_data(lens), 'rms_px': round(lens.rms_px, 4),
                                    'held_out_px': round(lens.held_out_px, 4), 'views': lens.views},
                                   default_flow_style=None, sort_keys=False)


def load_lens(path: str | Path) -> Lens:
    """A lens YAML (lens_yaml's format, or a floor calibration file that carries a lens)."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
        matrix = np.asarray(raw['camera_matrix'], dtype=float)
        coeffs = np.asarray(raw['distortion'], dtype=float).ravel()
        size = tuple(int(n) for n in raw['image_size'])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f'{path}: not a lens file (camera_matrix, distortion, image_size): {exc}') from None
    if matrix.shape != (3, 3) or len(size) != 2 or coeffs.size not in (4, 5, 8, 12, 14):
        raise CalibrationError(f'{path}: camera_matrix must be 3x3, distortion 4-14 numbers, image_size [w, h]')
    return Lens(matrix, coeffs, size, float(raw.get('rms_px', 'nan')), float(raw.get('held_out_px', 'nan')),
                int(raw.get('views', 0)))


def chessboard_corners(frame: NDArray[np.uint8], pattern: tuple[int, int]) -> FloatArray | None:
    """Sub-pixel inner corners (N, 2) [px] of a chessboard with ``pattern`` (columns, rows) inner
    corners, or None if it is not (fully) in the frame."""
    grey = check_frame(frame)
    found, corners = cv2.findChessboardCornersSB(grey, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    if not found:
        return None
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate_lens(views: Sequence[FloatArray], pattern: tuple[int, int], square: float,
                   image_size: tuple[int, int], folds: int = 5) -> Lens:
    """Intrinsics from chessboard corner sets (one per view) of ``pattern`` inner corners,
    ``square`` apart (any unit). The held-out error is the RMS reprojection error of each fold's
    views under the intrinsics fitted to the other folds (their pose from solvePnP)."""
    if len(views) < 6:
        raise CalibrationError(f'need at least 6 chessboard views (15-30 recommended), got {len(views)}')
    board = np.zeros((pattern[0] * pattern[1], 3), dtype=np.float32)
    board[:, :2] = np.mgrid[0:pattern[0], 0:pattern[1]].T.reshape(-1, 2) * square
    image_points = [v.reshape(-1, 1, 2).astype(np.float32) for v in views]

    def fit(indices: Sequence[int]) -> tuple[float, NDArray, NDArray]:
        rms, matrix, coeffs, _, _ = cv2.calibrateCamera([board] * len(indices), [image_points[i] for i in indices],
                                                        image_size, None, None)
        return float(rms), matrix, coeffs

    rms, matrix, coeffs = fit(range(len(views)))
    squared, count = 0.0, 0
    order = np.arange(len(views))
    for fold in range(min(folds, len(views))):
        held = order[fold::folds]
        _, fold_matrix, fold_coeffs = fit([int(i) for i in order if i % folds != fold])
        for i in held:
            ok, rvec, tvec = cv2.solvePnP(board, image_points[i], fold_matrix, fold_coeffs)
            if not ok:
                continue
            seen, _ = cv2.projectPoints(board, rvec, tvec, fold_matrix, fold_coeffs)
            squared += float(np.sum((seen - image_points[i]) ** 2))
            count += len(board)
    held_out = float(np.sqrt(squared / count)) if count else float('nan')
    return Lens(matrix.astype(float), coeffs.astype(float).ravel(), (int(image_size[0]), int(image_size[1])), rms,
                held_out, len(views))


def parse_point(text: str) -> tuple[int, tuple[float, float]]:
    """``AGENT=X,Y`` (metres) -> (agent, (x, y)); ValueError otherwise."""
    agent, sep, coords = text.partition('=')
    parts = coords.split(',')
    try:
        if not sep or len(parts) != 2:
            raise ValueError
        point = (float(parts[0]), float(parts[1]))
        number = int(agent)
    except ValueError:
        raise ValueError(f'--point must look like AGENT=X,Y (metres), got {text!r}') from None
    if not all(np.isfinite(point)) or number < 0:
        raise ValueError(f'--point {text!r}: the agent must be >= 0 and X, Y finite')
    return number, point


def parse_pattern(text: str) -> tuple[int, int]:
    """``COLSxROWS`` inner corners -> (cols, rows); ValueError otherwise."""
    cols, sep, rows = text.lower().partition('x')
    try:
        pattern = (int(cols), int(rows))
    except ValueError:
        pattern = (0, 0)
    if not sep or min(pattern) < 2:
        raise ValueError(f'--chessboard must look like 9x6 (inner corners, at least 2x2), got {text!r}')
    return pattern


def frames_of(source: str, count: int) -> Iterator[NDArray[np.uint8]]:
    """Grey frames of an image file, a folder of images (sorted), a video file/URL or a camera index."""
    path = Path(source)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise CalibrationError(f'no images ({", ".join(IMAGE_SUFFIXES)}) in {source}')
        for file in files[:count]:
            yield _read_image(file)
        return
    if path.suffix.lower() in IMAGE_SUFFIXES:
        yield _read_image(path)
        return
    capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not capture.isOpened():
        raise CalibrationError(f'cannot open camera/video {source!r}')
    try:
        for _ in range(count):
            ok, frame = capture.read()
            if not ok:
                break
            yield check_frame(frame)
    finally:
        capture.release()


def _read_image(path: Path) -> NDArray[np.uint8]:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise CalibrationError(f'cannot read image {path}')
    return image


def _lens_main(args: argparse.Namespace) -> int:
    pattern = parse_pattern(args.chessboard)
    if not args.square_mm > 0:
        raise ValueError('--square-mm must be > 0')
    views, size, frames = [], None, 0
    for frame in frames_of(args.source, args.frames):
        frames += 1
        if size is not None and (frame.shape[1], frame.shape[0]) != size:
            raise CalibrationError(f'frames change size: {size} then {frame.shape[1]}x{frame.shape[0]}')
        size = (frame.shape[1], frame.shape[0])
        corners = chessboard_corners(frame, pattern)
        if corners is not None:
            views.append(corners)
    if size is None:
        raise CalibrationError('no frames to calibrate from')
    lens = calibrate_lens(views, pattern, args.square_mm / 1000.0, size)
    Path(args.output).write_text(lens_yaml(lens))
    print(f'wrote {args.output}: {len(views)} chessboard views of {frames} frames ({size[0]}x{size[1]}), '
          f'reprojection error {lens.rms_px:.3f} px in the fit, {lens.held_out_px:.3f} px on views left out')
    if lens.held_out_px > 1.0:
        print('iocs-calibrate: the held-out error is above 1 px: show the board at more places and tilts, '
              'covering the image corners', file=sys.stderr)
    return 0


def _floor_main(args: argparse.Namespace) -> int:
    world = dict(parse_point(p) for p in args.point)
    if len(world) < 4:
        raise ValueError(f'give at least 4 --point (5 or more to measure the error), got {len(world)}')
    lens = load_lens(args.lens) if args.lens else None
    n = max(world) + 1
    detector = OrbDetector(n, args.marker_size_px) if args.detector == 'orb' else ArucoDetector(n)
    frames = frames_of(args.source, args.frames)
    if lens is not None:
        frames = (_same_size(f, lens.image_size) for f in frames)
    pixels = marker_pixels(frames, detector, world)
    fit = calibrate(pixels, world, lens)
    Path(args.output).write_text(calibration_yaml(pixels, world, lens))
    if fit.leave_one_out is None:
        print(f'wrote {args.output}: 4 points fit a floor homography exactly, so its error cannot be measured: '
              'add a fifth point (or more, spread over the arena) to get a leave-one-out error')
    else:
        print(f'wrote {args.output}: {len(world)} points, leave-one-out error {fit.leave_one_out * 1e3:.1f} mm '
              f'(largest; each point predicted from the others), fit residual {fit.residual * 1e3:.1f} mm')
    return 0


def _same_size(frame: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    if (frame.shape[1], frame.shape[0]) != tuple(size):
        raise CalibrationError(f'frames are {frame.shape[1]}x{frame.shape[0]}, the lens was calibrated at '
                               f'{size[0]}x{size[1]}')
    return frame


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='iocs-calibrate', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--source', required=True,
                        help="camera index ('0'), video file/URL, an image file or a folder of images")
    parser.add_argument('--output', required=True, help='calibration YAML to write')
    parser.add_argument('--frames', type=int, default=30, help='frames to use (default 30; lens: up to this many)')
    floor = parser.add_argument_group('floor')
    floor.add_argument('--point', action='append', default=[], metavar='AGENT=X,Y',
                       help="a marker's agent id and its floor point in metres (at least 4; 5+ to measure the error)")
    floor.add_argument('--detector', choices=('orb', 'aruco'), default='orb')
    floor.add_argument('--marker-size-px', type=float, default=40, help='marker side in the image (ORB)')
    floor.add_argument('--lens', help='lens YAML (iocs-calibrate --chessboard) to undistort with')
    lens = parser.add_argument_group('lens')
    lens.add_argument('--chessboard', metavar='COLSxROWS', help='calibrate the lens from a chessboard of this many '
                                                                 'inner corners instead of the floor')
    lens.add_argument('--square-mm', type=float, default=25.0, help='chessboard square side [mm]')
    args = parser.parse_args(argv)
    try:
        if args.chessboard:
            if args.point:
                raise ValueError('--chessboard calibrates the lens; calibrate the floor (--point) in a second run')
            return _lens_main(args)
        return _floor_main(args)
    except (ValueError, CalibrationError) as exc:
        print(f'iocs-calibrate: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
