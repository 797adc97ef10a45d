"""Floor calibration from markers laid on known floor points: ``iocs-calibrate``.

Put four or more markers (those of agents 0, 1, ... as printed by ``iocs-markers``) flat on floor
points whose world coordinates you know, e.g. the arena's corners, and run::

    iocs-calibrate --source 0 --marker-size-px 40 \\
        --point 0=0,0 --point 1=1.6,0 --point 2=1.6,1.2 --point 3=0,1.2 --output config/camera/floor.yaml

It finds the markers in ``--frames`` frames of the camera (or a video or image file), averages
their pixel centres, fits the floor homography and writes the YAML that
:func:`iocs_vision.calibration.load_calibration` reads, printing the reprojection error. Markers
lying on the floor are at height 0; the robots' ``marker_height`` is a separate key of the file.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray

from iocs_vision.calibration import CalibrationError, FloorCalibration
from iocs_vision.detect import ArucoDetector, OrbDetector, check_frame
from iocs_vision.markers import orb_template

FloatArray = NDArray[np.float64]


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


def calibrate(pixels: Mapping[int, FloatArray], world: Mapping[int, tuple[float, float]]
              ) -> tuple[FloorCalibration, float]:
    """The floor calibration of marker pixels and their world points [m], and the largest
    reprojection error [m] (world point against the calibrated position of its pixel)."""
    agents = sorted(world)
    if len(agents) < 4:
        raise CalibrationError(f'need at least 4 floor points, got {len(agents)}')
    px = np.array([pixels[a] for a in agents], dtype=float)
    wd = np.array([world[a] for a in agents], dtype=float)
    cal = FloorCalibration.from_points(px, wd)
    error = float(np.max(np.linalg.norm(cal.to_world(px) - wd, axis=1)))
    return cal, error


def calibration_yaml(pixels: Mapping[int, FloatArray], world: Mapping[int, tuple[float, float]]) -> str:
    """The calibration file text (load_calibration's format) for these points."""
    agents = sorted(world)
    data = {'pixels': [[round(float(c), 2) for c in pixels[a]] for a in agents],
            'world': [[float(c) for c in world[a]] for a in agents]}
    header = ('# Floor calibration written by iocs-calibrate: marker pixels and their floor points [m].\n'
              '# Add camera_height, camera_foot and marker_height for the marker-height correction.\n')
    return header + yaml.safe_dump(data, default_flow_style=None, sort_keys=False)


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


def _frames(source: str, count: int) -> Iterable[NDArray[np.uint8]]:
    import cv2

    if Path(source).suffix.lower() in ('.png', '.jpg', '.jpeg', '.bmp'):
        image = cv2.imread(source, cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CalibrationError(f'cannot read image {source}')
        yield image
        return
    capture = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not capture.isOpened():
        raise CalibrationError(f'cannot open camera/video {source!r}')
    try:
        for _ in range(count):
            ok, frame = capture.read()
            if not ok:
                break
            yield frame
    finally:
        capture.release()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='iocs-calibrate', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--source', required=True, help="camera index ('0'), video file/URL, or an image file")
    parser.add_argument('--point', action='append', default=[], metavar='AGENT=X,Y',
                        help="a marker's agent id and its floor point in metres (at least 4)")
    parser.add_argument('--detector', choices=('orb', 'aruco'), default='orb')
    parser.add_argument('--marker-size-px', type=int, default=40, help='marker side in the image (ORB)')
    parser.add_argument('--frames', type=int, default=30, help='frames to average (default 30)')
    parser.add_argument('--output', required=True, help='calibration YAML to write')
    args = parser.parse_args(argv)
    try:
        world = dict(parse_point(p) for p in args.point)
        if len(world) < 4:
            raise ValueError(f'give at least 4 --point, got {len(world)}')
        n = max(world) + 1
        detector = (OrbDetector([orb_template(i, args.marker_size_px) for i in range(n)]) if args.detector == 'orb'
                    else ArucoDetector(n))
        pixels = marker_pixels(_frames(args.source, args.frames), detector, world)
        _, error = calibrate(pixels, world)
    except (ValueError, CalibrationError) as exc:
        print(f'iocs-calibrate: {exc}', file=sys.stderr)
        return 2
    Path(args.output).write_text(calibration_yaml(pixels, world))
    print(f'wrote {args.output}: {len(world)} points, largest reprojection error {error * 1e3:.1f} mm')
    return 0


if __name__ == '__main__':
    sys.exit(main())
