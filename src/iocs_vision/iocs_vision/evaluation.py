"""Detectors tried as a user's camera sees the printed markers: photographed frames with ground
truth, and the one scoring loop of the tests and ``bench/vision_detect.py``. Pure (no ROS).

The frames do not come from the detector's templates: :func:`printed_markers` reads the PNGs that
``iocs-markers`` writes and crops them to the marker square, and :func:`photograph` images that
print (300 dpi, thousands of pixels) onto a floor the way a camera does, on a 4x finer grid box-
averaged down (each frame pixel is the mean of what it covers), then lighting, motion blur,
defocus, noise, lens distortion and JPEG.

Ground truth convention (one for all): ``(u, v)`` is where the marker's centre appears, in OpenCV's
pixel-centre convention (pixel (0, 0) covers [-0.5, 0.5]^2); the image heading ``a`` is that of
``iocs_vision.detect`` (the marker's +x axis, the robot's forward, points along ``(cos a, -sin a)``);
``side`` is the marker's side in the image [px].
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from iocs_vision.calibration import distort_pixels, undistort_pixels
from iocs_vision.markers import marker_sheet, png_pixels_per_metre

Frame = NDArray[np.uint8]
SUPERSAMPLE = 4  # frame pixels are box averages over SUPERSAMPLE x SUPERSAMPLE finer samples


@dataclass(frozen=True)
class Condition:
    """How a frame looks.

    Attributes:
        noise: Gaussian noise sigma [grey levels].
        motion_blur: length of a straight motion blur at a random angle [px], 0 = none.
        defocus: radius of a disc (defocus) blur [px], 0 = none.
        jpeg: JPEG quality of a round trip, 0 = none.
        light: uneven lighting: the gain varies by about +-light/2 across the frame (a random
            gradient and vignetting), applied to floor and markers alike.
        floor: plain (one grey), gradient (a brightness ramp) or textured (carpet, wood or tiles).
        distortion: radial lens distortion k1 of the camera in :func:`lens` (0: none); truth is
            then where the marker's centre appears in the distorted frame.
        scale_jitter: markers appear this much larger or smaller (uniform) than the nominal side.
        floor_grey: the floor's grey level [0-255] before lighting (None: random, 70-190).
    """

    name: str = 'moderate'
    noise: float = 5.0
    motion_blur: float = 0.0
    defocus: float = 0.0
    jpeg: int = 0
    light: float = 0.2
    floor: str = 'plain'
    distortion: float = 0.0
    scale_jitter: float = 0.05
    floor_grey: float | None = None


# The conditions of the tests and the bench. "moderate" is the everyday case (noise sigma 5, mild
# lighting change, markers 5 % off their nominal size); each other one adds one difficulty.
CONDITIONS: dict[str, Condition] = {c.name: c for c in (
    Condition('moderate'),
    Condition('noise', noise=12.0),
    Condition('blur', noise=3.0, motion_blur=6.0),
    Condition('defocus', noise=3.0, defocus=2.0),
    Condition('jpeg', noise=3.0, jpeg=50),
    Condition('light', noise=4.0, light=0.9, floor='gradient'),
    Condition('texture', noise=4.0, floor='textured'),
    Condition('distortion', noise=4.0, distortion=-0.25),
)}


def lens(size: tuple[int, int], k1: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Camera matrix and distortion coefficients of a webcam-like lens for ``size`` (width, height):
    focal length 0.9 width, principal point a little off centre, radial k1 (k2 = -k1 / 4) and a
    small tangential term."""
    width, height = size
    f = 0.9 * width
    matrix = np.array([[f, 0.0, (width - 1) / 2 + 3.0], [0.0, f, (height - 1) / 2 - 2.0], [0.0, 0.0, 1.0]])
    return matrix, np.array([k1, -k1 / 4, 0.001 * np.sign(k1), -0.0005 * np.sign(k1), 0.0])


def printed_markers(directory: str | Path, kind: str, agents: int, size_mm: float) -> list[Frame]:
    """The marker squares of the PNGs that ``iocs-markers`` wrote into ``directory``, as printed.

    The sheet's layout is the one :func:`iocs_vision.markers.marker_sheet` uses; a PNG whose
    resolution (pHYs) does not print the square at ``size_mm`` raises ValueError.
    """
    layout = marker_sheet(kind, 0, size_mm)
    out = []
    for agent in range(agents):
        path = Path(directory) / f'agent_{agent}_{kind}.png'
        data = path.read_bytes()
        ppm = png_pixels_per_metre(data)
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if ppm is None or image.shape != layout.image.shape or abs(layout.side / ppm * 1000.0 - size_mm) > 0.01:
            raise ValueError(f'{path}: does not print at {size_mm} mm (pHYs {ppm} px/m, {image.shape[::-1]} px)')
        out.append(image[layout.top:layout.top + layout.side, layout.left:layout.left + layout.side].copy())
    return out


def place_markers(rng: np.random.Generator, count: int, side: float, size: tuple[int, int] = (640, 480),
                  jitter: float = 0.05, gap: float = 1.0) -> NDArray[np.float64]:
    """``count`` random marker poses (u, v, heading, side) in a frame of ``size``, fully inside it
    and not overlapping (centres at least ``gap`` x the larger diagonal apart: gap 1 lets markers
    touch at the worst heading)."""
    width, height = size
    for _attempt in range(200):
        sides = side * rng.uniform(1.0 - jitter, 1.0 + jitter, count)
        poses = np.empty((count, 4))
        ok = True
        for i in range(count):
            reach = sides[i] * math.sqrt(0.5) + 2.0
            for _try in range(200):
                u, v = rng.uniform(reach, width - 1 - reach), rng.uniform(reach, height - 1 - reach)
                if all(math.hypot(u - poses[j, 0], v - poses[j, 1]) >= gap * math.sqrt(0.5) * (sides[i] + poses[j, 3])
                       for j in range(i)):
                    break
            else:
                ok = False
                break
            poses[i] = (u, v, rng.uniform(-math.pi, math.pi), sides[i])
        if ok:
            return poses
    raise ValueError(f'cannot place {count} markers of {side} px in {width}x{height} without overlap')


def photograph(markers: list[Frame], poses: NDArray[np.float64], condition: Condition, rng: np.random.Generator,
               size: tuple[int, int] = (640, 480), ink: float | None = None,
               paper: float | None = None) -> tuple[Frame, NDArray[np.float64]]:
    """A grey frame of the printed ``markers[i]`` at ``poses[i]`` (u, v, heading, side) and the
    ground truth (N, 3) of (u, v, heading), moved by the lens if ``condition.distortion``.

    Black ink and white paper reflect ``ink`` and ``paper`` grey levels (random if None) before
    the lighting gain.
    """
    width, height = size
    ink = float(rng.uniform(15, 45)) if ink is None else ink
    paper = float(rng.uniform(190, 235)) if paper is None else paper
    frame = _floor(condition.floor, size, rng, condition.floor_grey)
    for marker, pose in zip(markers, poses, strict=True):
        _print_onto(frame, marker, pose, ink, paper)
    if condition.light:
        frame *= _lighting(size, condition.light, rng)
    truth = poses[:, :3].copy()
    if condition.distortion:
        matrix, coeffs = lens(size, condition.distortion)
        map_x, map_y = _distortion_maps(size, condition.distortion)
        frame = cv2.remap(frame, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        ahead = poses[:, :2] + np.column_stack([np.cos(poses[:, 2]), -np.sin(poses[:, 2])])
        centre, front = distort_pixels(poses[:, :2], matrix, coeffs), distort_pixels(ahead, matrix, coeffs)
        truth = np.column_stack([centre, np.arctan2(-(front[:, 1] - centre[:, 1]), front[:, 0] - centre[:, 0])])
    if condition.motion_blur > 0:
        frame = cv2.filter2D(frame, -1, motion_kernel(condition.motion_blur, float(rng.uniform(0, math.pi))),
                             borderType=cv2.BORDER_REFLECT)
    if condition.defocus > 0:
        frame = cv2.filter2D(frame, -1, disc_kernel(condition.defocus), borderType=cv2.BORDER_REFLECT)
    if condition.noise > 0:
        frame += rng.standard_normal(frame.shape, dtype=np.float32) * np.float32(condition.noise)
    out = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
    if condition.jpeg:
        ok, data = cv2.imencode('.jpg', out, [cv2.IMWRITE_JPEG_QUALITY, int(condition.jpeg)])
        out = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    return out, truth


_DOWNSCALED: dict[tuple[int, int], tuple[Frame, NDArray[np.float32]]] = {}


def _downscaled(marker: Frame, size: int) -> NDArray[np.float32]:
    """The print box-averaged to ``size`` px [0, 1] (cached: a trial reuses a few sizes; prints are
    not modified once photographed).

    The cache holds the print itself, so its id cannot be reused by another array while the entry
    lives (a key of the data address alone handed a freed print's image to a new array of the
    same shape: a test saw another marker drawn, 2 px off).
    """
    key = (id(marker), size)
    entry = _DOWNSCALED.get(key)
    if entry is None or entry[0] is not marker:
        if len(_DOWNSCALED) > 256:
            _DOWNSCALED.clear()
        scaled = cv2.resize(marker, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        entry = _DOWNSCALED[key] = (marker, scaled)
    return entry[1]


def _print_onto(frame: NDArray[np.float32], marker: Frame, pose: NDArray[np.float64], ink: float,
                paper: float) -> None:
    """Box-average the print ``marker`` at ``pose`` (u, v, heading, side) into ``frame``, in place.

    The frame patch under the marker is copied to a k-times finer grid (each pixel's value k x k
    times), the print is warped onto it there, and the fine grid is box-averaged back: an edge
    pixel gets the floor and the marker in proportion to what it covers (to 1/k px).
    """
    u, v, heading, side = (float(c) for c in pose)
    k = SUPERSAMPLE if side <= 60 else max(2, SUPERSAMPLE // 2)  # large markers: edges are few
    half = int(math.ceil(side * math.sqrt(0.5))) + 2
    x0, y0 = int(math.floor(u)) - half, int(math.floor(v)) - half
    box = 2 * half + 1
    fx0, fy0 = max(x0, 0), max(y0, 0)
    fx1, fy1 = min(x0 + box, frame.shape[1]), min(y0 + box, frame.shape[0])
    if fx0 >= fx1 or fy0 >= fy1:
        return
    # The print at about the fine grid's size (exact box averages, sizes in steps of 8 fine px),
    # then one small warp onto the fine grid.
    inter = max(8, 8 * int(round(side * k / 8)))
    source = ink + (paper - ink) * _downscaled(marker, inter)
    scale = side * k / inter
    c, s = math.cos(heading), math.sin(heading)
    # Fine-grid coordinates j of a frame point x: j = k (x - fx0) + (k - 1) / 2.
    centre_j = (k * (u - fx0) + (k - 1) / 2, k * (v - fy0) + (k - 1) / 2)
    rotation = scale * np.array([[c, s], [-s, c]])  # marker +x -> image (cos a, -sin a)
    shift = np.array(centre_j) - rotation @ np.array([(inter - 1) / 2, (inter - 1) / 2])
    patch = frame[fy0:fy1, fx0:fx1]
    fine = cv2.resize(patch, (patch.shape[1] * k, patch.shape[0] * k), interpolation=cv2.INTER_NEAREST)
    cv2.warpAffine(source, np.hstack([rotation, shift[:, None]]), (fine.shape[1], fine.shape[0]), dst=fine,
                   flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
    patch[...] = cv2.resize(fine, (patch.shape[1], patch.shape[0]), interpolation=cv2.INTER_AREA)


def motion_kernel(length: float, angle: float) -> NDArray[np.float32]:
    """A straight motion blur of ``length`` px along ``angle`` [rad], centred (no shift), sum 1."""
    size = int(math.ceil(length)) | 1
    size += 2
    kernel = np.zeros((size, size), dtype=np.float32)
    centre = (size - 1) / 2
    for t in np.linspace(-length / 2, length / 2, int(8 * length) + 1):
        x, y = centre + t * math.cos(angle), centre + t * math.sin(angle)
        ix, iy = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - ix, y - iy
        kernel[iy, ix] += (1 - fx) * (1 - fy)
        kernel[iy, ix + 1] += fx * (1 - fy)
        kernel[iy + 1, ix] += (1 - fx) * fy
        kernel[iy + 1, ix + 1] += fx * fy
    return kernel / kernel.sum()


def disc_kernel(radius: float) -> NDArray[np.float32]:
    """A defocus blur: a disc of ``radius`` px (pixel coverage on an 8x finer grid), sum 1."""
    half = int(math.ceil(radius))
    n = 8 * (2 * half + 1)
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / 8 - (half + 0.5)
    fine = (x * x + y * y <= radius * radius).astype(np.float32)
    kernel = fine.reshape(2 * half + 1, 8, 2 * half + 1, 8).sum(axis=(1, 3))
    return kernel / kernel.sum()


def _floor(kind: str, size: tuple[int, int], rng: np.random.Generator, grey_level: float | None = None
           ) -> NDArray[np.float32]:
    width, height = size
    grey = np.float32(rng.uniform(70, 190))  # drawn either way: a given grey leaves the rest of the scene as it was
    if grey_level is not None:
        grey = np.float32(grey_level)
    if kind == 'plain':
        return np.full((height, width), grey, dtype=np.float32)
    if kind == 'gradient':
        x, y = _grid(size)
        angle = rng.uniform(0, 2 * math.pi)
        ramp = np.float32(math.cos(angle)) * x + np.float32(math.sin(angle)) * y
        return grey + np.float32(rng.uniform(50, 100)) * ramp
    if kind == 'textured':
        texture = _texture(str(rng.choice(['carpet', 'wood', 'tiles'])), size, int(rng.integers(3)))
        if rng.random() < 0.5:
            texture = texture[::-1]
        if rng.random() < 0.5:
            texture = texture[:, ::-1]
        return grey + texture
    raise ValueError(f'floor must be plain, gradient or textured, got {kind!r}')


@functools.lru_cache(maxsize=16)
def _texture(kind: str, size: tuple[int, int], variant: int) -> NDArray[np.float32]:
    """Carpet (fine blotchy noise), wood (streaks along a random direction) or tiles (grout lines)
    around 0 grey levels; three variants of each, made once (a frame flips one and adds its grey)."""
    width, height = size
    rng = np.random.default_rng([variant, _stable_hash(kind), width, height])

    def smooth_noise(sigma_x: float, sigma_y: float, shape: tuple[int, int]) -> NDArray[np.float32]:
        noise = cv2.GaussianBlur(rng.standard_normal(shape, dtype=np.float32), (0, 0), sigma_x, sigmaY=sigma_y)
        return noise / max(float(noise.std()), 1e-6)

    if kind == 'carpet':
        field_ = 10.0 * smooth_noise(1.0, 1.0, (height, width)) + 8.0 * smooth_noise(4.0, 4.0, (height, width))
    elif kind == 'wood':
        big = int(math.hypot(width, height)) + 4
        grain = 14.0 * smooth_noise(25.0, 1.2, (big, big)) + 6.0 * smooth_noise(60.0, 6.0, (big, big))
        turn = cv2.getRotationMatrix2D((big / 2, big / 2), float(rng.uniform(0, 180)), 1.0)
        turn[:, 2] -= ((big - width) / 2, (big - height) / 2)
        field_ = cv2.warpAffine(grain, turn, (width, height), flags=cv2.INTER_LINEAR)
    else:
        field_ = 5.0 * smooth_noise(1.5, 1.5, (height, width))
        period = float(rng.uniform(90, 160))
        y, x = np.mgrid[0:height, 0:width].astype(np.float32)
        for coord in (x + rng.uniform(0, period), y + rng.uniform(0, period)):
            distance = np.abs(np.mod(coord, period) - period / 2) - (period / 2 - 1.5)
            field_ -= 45.0 * np.clip(distance, 0.0, 1.5) / 1.5
    field_ = field_.astype(np.float32)
    field_.setflags(write=False)
    return field_


@functools.lru_cache(maxsize=4)
def _grid(size: tuple[int, int]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Pixel coordinates (x, y) of a frame, centred and divided by its diagonal."""
    width, height = size
    diag = math.hypot(width, height)
    x = ((np.arange(width, dtype=np.float32) - width / 2) / diag)[None, :]
    y = ((np.arange(height, dtype=np.float32) - height / 2) / diag)[:, None]
    return x, y


def _lighting(size: tuple[int, int], amount: float, rng: np.random.Generator) -> NDArray[np.float32]:
    x, y = _grid(size)
    cx, cy = rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)
    angle = rng.uniform(0, 2 * math.pi)
    ramp = np.float32(math.cos(angle)) * x + np.float32(math.sin(angle)) * y
    vignette = (x - np.float32(cx)) ** 2 + (y - np.float32(cy)) ** 2
    gain = np.float32(1.0 + 0.1 * amount) + np.float32(amount) * (ramp - np.float32(0.5) * vignette)
    return np.maximum(gain, np.float32(0.2))


def _distortion_maps(size: tuple[int, int], k1: float) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    return distortion_maps(size, *lens(size, k1))


def distortion_maps(size: tuple[int, int], camera_matrix: NDArray[np.float64],
                    distortion: NDArray[np.float64]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """remap() maps of a lens: for each pixel of the distorted frame, where it is in the ideal one."""
    return _maps(tuple(size), tuple(np.asarray(camera_matrix, float).ravel()), tuple(np.asarray(distortion, float)
                                                                                   .ravel()))


@functools.lru_cache(maxsize=4)
def _maps(size: tuple[int, int], matrix: tuple[float, ...], coeffs: tuple[float, ...]
          ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    width, height = size
    grid = np.stack(np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float)), axis=-1)
    ideal = undistort_pixels(grid.reshape(-1, 2), np.reshape(matrix, (3, 3)), np.array(coeffs)).reshape(height,
                                                                                                     width, 2)
    map_x, map_y = ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32)
    map_x.setflags(write=False)
    map_y.setflags(write=False)
    return map_x, map_y


def chessboard_photo(pattern: tuple[int, int], rvec: NDArray[np.float64], tvec: NDArray[np.float64],
                     camera_matrix: NDArray[np.float64], distortion: NDArray[np.float64], size: tuple[int, int],
                     rng: np.random.Generator, noise: float = 2.0) -> Frame:
    """A grey frame of a chessboard with ``pattern`` inner corners (squares of 1 unit, board origin
    at its first inner corner), posed by ``rvec``/``tvec`` in front of the camera and seen through
    the lens: the ideal view is drawn with a homography, then distorted with remap()."""
    cols, rows = pattern
    per = 32  # board image px per square
    board = np.full(((rows + 3) * per, (cols + 3) * per), 230, dtype=np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                board[(r + 1) * per:(r + 2) * per, (c + 1) * per:(c + 2) * per] = 25
    # board image px -> board plane units: inner corner (0, 0) is at board px (2 per - 0.5, 2 per - 0.5)
    to_plane = np.array([[1 / per, 0, -(2 * per - 0.5) / per], [0, 1 / per, -(2 * per - 0.5) / per], [0, 0, 1]])
    rotation, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float))
    plane_to_image = camera_matrix @ np.column_stack([rotation[:, 0], rotation[:, 1], np.asarray(tvec, float).ravel()])
    ideal = cv2.warpPerspective(board.astype(np.float32), plane_to_image @ to_plane, size, flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=120)
    map_x, map_y = distortion_maps(size, camera_matrix, distortion)
    frame = cv2.remap(ideal, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=120)
    frame = cv2.GaussianBlur(frame, (0, 0), 0.6)
    frame += rng.standard_normal(frame.shape, dtype=np.float32) * np.float32(noise)
    return np.clip(np.rint(frame), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Trial:
    """A set of frames: ``agents`` markers of ``kind`` at about ``side`` px in ``count`` frames."""

    kind: str
    side: float
    agents: int
    condition: Condition
    count: int
    seed: int = 0
    size: tuple[int, int] = (640, 480)
    gap: float = 1.05


def trial_frames(trial: Trial, markers: list[Frame]) -> Iterator[tuple[Frame, NDArray[np.float64]]]:
    """The frames of ``trial`` (shuffled single frames: each one a fresh random scene) with truth."""
    rng = np.random.default_rng([trial.seed, int(trial.side * 10), trial.agents, _stable_hash(trial.condition.name)])
    for _ in range(trial.count):
        poses = place_markers(rng, trial.agents, trial.side, trial.size, trial.condition.scale_jitter, trial.gap)
        yield photograph(markers[:trial.agents], poses, trial.condition, rng, trial.size)


def _stable_hash(text: str) -> int:
    return int.from_bytes(text.encode()[:8].ljust(8, b'\0'), 'little') & 0x7FFFFFFF


@dataclass
class Score:
    """What a detector did on a set of frames (see :func:`score_frames`)."""

    markers: int = 0  # markers in the frames
    found: int = 0  # reported within the tolerance of their own marker, heading right
    wrong_marker: int = 0  # reported on another robot's marker: a wrong pose
    wrong_heading: int = 0  # on their own marker, heading more than 0.5 rad off
    spurious: int = 0  # reported where no marker is
    frames: int = 0
    seconds: float = 0.0  # CPU time of the detector's thread (cv2.setNumThreads(1): one core) [s]
    position: list[float] = field(default_factory=list)  # |error| of found markers [px]
    heading: list[float] = field(default_factory=list)  # |heading error| of found markers [rad]
    image_error: list[tuple[float, float]] = field(default_factory=list)  # signed (du, dv) [px]
    marker_error: list[tuple[float, float]] = field(default_factory=list)  # signed, along the marker's x, y [px]

    @property
    def found_fraction(self) -> float:
        return self.found / self.markers if self.markers else math.nan

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else math.nan

    def position_percentiles(self) -> tuple[float, float]:
        return _percentiles(self.position)

    def heading_percentiles(self) -> tuple[float, float]:
        return _percentiles(self.heading)

    def bias(self) -> tuple[float, float, float, float]:
        """Mean signed error: (du, dv) in image axes and (x, y) in the marker's axes [px]."""
        image = np.mean(self.image_error, axis=0) if self.image_error else (math.nan, math.nan)
        marker = np.mean(self.marker_error, axis=0) if self.marker_error else (math.nan, math.nan)
        return float(image[0]), float(image[1]), float(marker[0]), float(marker[1])

    def merge(self, other: Score) -> Score:
        merged = replace(self)
        for name in ('markers', 'found', 'wrong_marker', 'wrong_heading', 'spurious', 'frames', 'seconds'):
            setattr(merged, name, getattr(self, name) + getattr(other, name))
        for name in ('position', 'heading', 'image_error', 'marker_error'):
            setattr(merged, name, getattr(self, name) + getattr(other, name))
        return merged

    def summary(self) -> dict[str, float]:
        p50, p95 = self.position_percentiles()
        h50, h95 = self.heading_percentiles()
        bu, bv, bx, by = self.bias()
        return {'found': self.found_fraction, 'wrong_marker': self.wrong_marker, 'wrong_heading': self.wrong_heading,
                'spurious': self.spurious, 'position_p50': p50, 'position_p95': p95, 'heading_p50': h50,
                'heading_p95': h95, 'bias_u': bu, 'bias_v': bv, 'bias_x': bx, 'bias_y': by, 'fps': self.fps}


def _percentiles(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    p50, p95 = np.percentile(values, [50, 95])
    return float(p50), float(p95)


Detect = Callable[[Frame, 'Mapping[int, tuple[float, float]] | None'], Mapping[int, Any]]


def score_frames(detect: Detect, frames: Iterable[tuple[Frame, NDArray[np.float64]]], side: float,
                 track: bool = False, seed: int = 0) -> Score:
    """Run ``detect(frame, predictions)`` on every frame and score it against the truth.

    A detection of agent i counts as found within max(2 px, side / 4) of marker i with its heading
    within 0.5 rad; within side / sqrt(2) of another marker it is a pose on another robot's marker;
    farther from all of them, spurious. ``track``: predictions are the true centres moved by up to
    a tenth of the side (a tracker's previous pose); otherwise none (acquisition only).
    """
    rng = np.random.default_rng(seed)
    score = Score()
    near, other = max(2.0, side / 4), side / math.sqrt(2.0)
    for frame, truth in frames:
        predictions = None
        if track:
            shift = rng.uniform(-0.1 * side, 0.1 * side, (len(truth), 2))
            predictions = {i: (float(truth[i, 0] + shift[i, 0]), float(truth[i, 1] + shift[i, 1]))
                           for i in range(len(truth))}
        start = time.thread_time()
        hits = detect(frame, predictions)
        score.seconds += time.thread_time() - start
        score.frames += 1
        score.markers += len(truth)
        for agent, hit in hits.items():
            distance = np.hypot(truth[:, 0] - hit.u, truth[:, 1] - hit.v)
            if agent < len(truth) and distance[agent] <= near:
                error = math.remainder(hit.heading - truth[agent, 2], 2 * math.pi)
                if abs(error) > 0.5:
                    score.wrong_heading += 1
                    continue
                score.found += 1
                du, dv = hit.u - truth[agent, 0], hit.v - truth[agent, 1]
                a = truth[agent, 2]
                score.position.append(math.hypot(du, dv))
                score.heading.append(abs(error))
                score.image_error.append((du, dv))
                score.marker_error.append((du * math.cos(a) - dv * math.sin(a), du * math.sin(a) + dv * math.cos(a)))
            elif np.any(distance <= other):
                score.wrong_marker += 1
            else:
                score.spurious += 1
    return score
