"""Camera pixels <-> floor metres: the one place where image coordinates become world poses.

Image coordinates ``(u, v)`` have v pointing down; the world frame is REP 103 (x, y in metres,
counter-clockwise yaw). A floor homography from at least four surveyed points maps one to the
other; a pose is mapped by transforming its centre and a point ahead of it. Markers sit above the
floor: with the camera ``camera_height`` above the point ``camera_foot`` (world), a marker at
``marker_height`` is seen displaced radially by ``H / (H - h)``; :meth:`FloorCalibration.to_world`
undoes that.

Lens distortion (optional): ``camera_matrix`` and ``distortion`` are OpenCV's intrinsics (from a
chessboard, ``iocs-calibrate --chessboard``). Pixels are then as the camera delivers them
(distorted); they are undistorted (into the same camera matrix) before the homography, which maps
undistorted pixels to the floor. The surveyed ``pixels`` of a calibration file are distorted
pixels too, as read off the raw image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


class CalibrationError(ValueError):
    """A calibration that cannot be used; the message names the file and the field."""


def undistort_pixels(pixels: ArrayLike, camera_matrix: ArrayLike, distortion: ArrayLike) -> FloatArray:
    """Ideal (undistorted) image points (..., 2) [px] of distorted ones, in the same camera matrix."""
    px = np.asarray(pixels, dtype=float)
    matrix = np.asarray(camera_matrix, dtype=float)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    # OpenCV's default is 5 fixed iterations: 0.1-1 px off at a webcam's corners.
    ideal = cv2.undistortPoints(px.reshape(-1, 1, 2), matrix, np.asarray(distortion, dtype=float), R=None, P=matrix,
                                criteria=criteria)
    return ideal.reshape(px.shape)


def distort_pixels(pixels: ArrayLike, camera_matrix: ArrayLike, distortion: ArrayLike) -> FloatArray:
    """Where ideal image points (..., 2) [px] appear through the lens (inverse of undistort_pixels)."""
    px = np.asarray(pixels, dtype=float)
    matrix = np.asarray(camera_matrix, dtype=float)
    flat = px.reshape(-1, 2)
    rays = np.column_stack([(flat[:, 0] - matrix[0, 2]) / matrix[0, 0], (flat[:, 1] - matrix[1, 2]) / matrix[1, 1],
                            np.ones(len(flat))])
    seen, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), matrix,
                                np.asarray(distortion, dtype=float))
    return seen.reshape(px.shape)


def checked_lens(camera_matrix: ArrayLike | None, distortion: ArrayLike | None
                 ) -> tuple[FloatArray, FloatArray] | None:
    """(camera matrix, distortion coefficients) as arrays, None for no lens; CalibrationError if unusable."""
    if camera_matrix is None and distortion is None:
        return None
    if camera_matrix is None or distortion is None:
        raise CalibrationError('camera_matrix and distortion go together')
    try:
        matrix = np.asarray(camera_matrix, dtype=float)
        coeffs = np.asarray(distortion, dtype=float).ravel()
    except (TypeError, ValueError):
        raise CalibrationError('camera_matrix and distortion must be numbers') from None
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)) or not matrix[0, 0] > 0 or not matrix[1, 1] > 0:
        raise CalibrationError('camera_matrix must be a finite 3x3 matrix with positive focal lengths')
    if coeffs.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(coeffs)):
        raise CalibrationError(f'distortion must be 4, 5, 8, 12 or 14 finite numbers, got {coeffs.size}')
    return matrix, coeffs


@dataclass(frozen=True)
class FloorCalibration:
    """Pixel <-> world mapping of a fixed top-view camera.

    Attributes:
        homography: 3x3, image pixels (undistorted) -> floor metres.
        camera_height: camera above the floor [m] (for the marker-height correction), or None.
        camera_foot: the floor point under the camera, world frame [m].
        marker_height: marker above the floor [m].
        camera_matrix, distortion: OpenCV intrinsics for undistortion, or None.
        image_size: (width, height) [px] the intrinsics belong to, or None (not checked).
    """

    homography: FloatArray
    camera_height: float | None = None
    camera_foot: tuple[float, float] = (0.0, 0.0)
    marker_height: float = 0.0
    camera_matrix: FloatArray | None = None
    distortion: FloatArray | None = None
    image_size: tuple[int, int] | None = None
    _inverse: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        h = np.asarray(self.homography, dtype=float)
        if h.shape != (3, 3) or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-15:
            raise CalibrationError('homography must be a finite, invertible 3x3 matrix')
        object.__setattr__(self, 'homography', h)
        object.__setattr__(self, '_inverse', np.linalg.inv(h))
        if self.camera_height is not None and not self.camera_height > self.marker_height >= 0:
            raise CalibrationError('camera_height must be above marker_height >= 0')
        lens = checked_lens(self.camera_matrix, self.distortion)
        if lens is not None:
            object.__setattr__(self, 'camera_matrix', lens[0])
            object.__setattr__(self, 'distortion', lens[1])
        if self.image_size is not None:
            size = tuple(int(n) for n in self.image_size)
            whole = all(float(a) == b for a, b in zip(self.image_size, size, strict=False))
            if len(size) != 2 or min(size) < 1 or not whole:
                raise CalibrationError(f'image_size must be [width, height] in pixels, got {self.image_size}')
            object.__setattr__(self, 'image_size', size)

    @classmethod
    def from_points(cls, pixels: ArrayLike, world: ArrayLike, **kwargs: Any) -> FloorCalibration:
        """From >= 4 surveyed points: pixel (u, v) as seen (distorted, if ``camera_matrix`` and
        ``distortion`` are given) and world (x, y) [m] of each."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        wd = np.asarray(world, dtype=float).reshape(-1, 2)
        if len(px) < 4 or len(px) != len(wd):
            raise CalibrationError(f'need at least 4 pixel/world point pairs, got {len(px)} and {len(wd)}')
        if not (np.all(np.isfinite(px)) and np.all(np.isfinite(wd))):
            raise CalibrationError('pixels and world points must be finite')
        lens = checked_lens(kwargs.get('camera_matrix'), kwargs.get('distortion'))
        if lens is not None:
            px = undistort_pixels(px, *lens)
        homography, _ = cv2.findHomography(px, wd, 0)
        if homography is None:
            raise CalibrationError('the points do not determine a homography (collinear?)')
        return cls(homography, **kwargs)

    @classmethod
    def for_arena(cls, width_px: int, height_px: int, metres_per_pixel: float) -> FloorCalibration:
        """The ideal camera of the paper's scenarios: pixel (u, v) = world (x, H - y) / mpp."""
        s = metres_per_pixel
        return cls(np.array([[s, 0.0, 0.0], [0.0, -s, height_px * s], [0.0, 0.0, 1.0]]))

    @classmethod
    def for_view(cls, lower: tuple[float, float], upper: tuple[float, float], width_px: int,
                 height_px: int) -> FloorCalibration:
        """An ideal top-view camera whose image is centred on the floor box ``lower``-``upper`` [m],
        with one scale (m/px) on both axes so that the whole box is in view."""
        span_x, span_y = upper[0] - lower[0], upper[1] - lower[1]
        if not (span_x > 0 and span_y > 0):
            raise CalibrationError(f'empty view box {lower} - {upper}')
        s = max(span_x / width_px, span_y / height_px)
        cx, cy = (lower[0] + upper[0]) / 2, (lower[1] + upper[1]) / 2
        return cls(np.array([[s, 0.0, cx - s * width_px / 2], [0.0, -s, cy + s * height_px / 2], [0.0, 0.0, 1.0]]))

    def to_world(self, pixels: ArrayLike) -> FloatArray:
        """Floor points (..., 2) [m] of image points (..., 2) [px] of markers at ``marker_height``."""
        px = np.asarray(pixels, dtype=float)
        flat = px.reshape(-1, 1, 2)
        if self.camera_matrix is not None:
            flat = undistort_pixels(flat, self.camera_matrix, self.distortion)
        world = cv2.perspectiveTransform(flat, self.homography).reshape(px.shape)
        if self.camera_height is not None and self.marker_height:
            foot = np.asarray(self.camera_foot)
            world = foot + (world - foot) * (self.camera_height - self.marker_height) / self.camera_height
        return world

    def to_pixels(self, world: ArrayLike) -> FloatArray:
        """Image points (..., 2) [px] where markers at ``marker_height`` over floor points (..., 2) appear."""
        wd = np.asarray(world, dtype=float)
        if self.camera_height is not None and self.marker_height:
            foot = np.asarray(self.camera_foot)
            wd = foot + (wd - foot) * self.camera_height / (self.camera_height - self.marker_height)
        px = cv2.perspectiveTransform(wd.reshape(-1, 1, 2), self._inverse).reshape(wd.shape)
        if self.camera_matrix is not None:
            px = distort_pixels(px, self.camera_matrix, self.distortion)
        return px

    def length_in_pixels(self, length: float, at: tuple[float, float]) -> float:
        """How many image pixels a floor length [m] at world point ``at`` spans (mean of x and y)."""
        x, y = at
        c, ex, ey = self.to_pixels(np.array([[x, y], [x + length, y], [x, y + length]]))
        return float(0.5 * (np.hypot(*(ex - c)) + np.hypot(*(ey - c))))

    def pose_to_world(self, u: float, v: float, image_heading: float, lever: float = 10.0) -> FloatArray:
        """World pose (x, y, yaw) of a marker at pixel (u, v) whose x axis points along
        ``(cos a, -sin a)`` in the image (``image_heading`` a, counter-clockwise as seen). The yaw is
        that of the world segment between the image points ``lever`` [px] behind and ahead (a
        central difference: exact to second order through a tilted or distorting camera)."""
        du, dv = 0.5 * lever * math.cos(image_heading), -0.5 * lever * math.sin(image_heading)
        centre, back, front = self.to_world(np.array([[u, v], [u - du, v - dv], [u + du, v + dv]]))
        return np.array([centre[0], centre[1], math.atan2(front[1] - back[1], front[0] - back[0])])

    def pose_to_pixels(self, pose: ArrayLike, lever: float = 0.01) -> tuple[float, float, float]:
        """Pixel (u, v) and image heading of a world pose (inverse of :meth:`pose_to_world`)."""
        x, y, yaw = (float(c) for c in np.asarray(pose, dtype=float))
        dx, dy = 0.5 * lever * math.cos(yaw), 0.5 * lever * math.sin(yaw)
        centre, back, front = self.to_pixels(np.array([[x, y], [x - dx, y - dy], [x + dx, y + dy]]))
        return float(centre[0]), float(centre[1]), math.atan2(-(front[1] - back[1]), front[0] - back[0])


CALIBRATION_KEYS = {
    'pixels': 'surveyed points in the image, [[u, v], ...] [px], as the camera delivers them (distorted)',
    'world': 'the same points on the floor, [[x, y], ...] [m], world frame (REP 103)',
    'camera_height': 'camera above the floor [m] (marker-height correction; optional)',
    'camera_foot': 'the floor point under the camera [x, y] [m] (optional)',
    'marker_height': 'markers above the floor [m] (optional, 0)',
    'camera_matrix': 'OpenCV camera matrix, 3x3 (iocs-calibrate --chessboard; optional)',
    'distortion': 'OpenCV distortion coefficients [k1, k2, p1, p2, k3, ...] (with camera_matrix)',
    'image_size': '[width, height] [px] of the frames the intrinsics belong to (optional)',
}


def load_calibration(path: str | Path) -> FloorCalibration:
    """A calibration YAML (keys: :data:`CALIBRATION_KEYS`); ``pixels`` and ``world`` are required."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise CalibrationError(f'{path}: cannot read: {exc}') from None
    allowed = set(CALIBRATION_KEYS)
    if not isinstance(raw, dict):
        raise CalibrationError(f'{path}: (top level): must be a mapping')
    for key in raw:
        if key not in allowed:
            raise CalibrationError(f'{path}: {key}: unknown key (allowed: {", ".join(sorted(allowed))})')
    for key in ('pixels', 'world'):
        if key not in raw:
            raise CalibrationError(f'{path}: {key}: missing')
    try:
        return FloorCalibration.from_points(
            raw['pixels'], raw['world'], camera_height=raw.get('camera_height'),
            camera_foot=tuple(raw.get('camera_foot', (0.0, 0.0))), marker_height=float(raw.get('marker_height', 0.0)),
            camera_matrix=None if raw.get('camera_matrix') is None else np.asarray(raw['camera_matrix'], dtype=float),
            distortion=None if raw.get('distortion') is None else np.asarray(raw['distortion'], dtype=float),
            image_size=None if raw.get('image_size') is None else tuple(raw['image_size']))
    except (CalibrationError, ValueError, TypeError) as exc:
        raise CalibrationError(f'{path}: {exc}') from None
