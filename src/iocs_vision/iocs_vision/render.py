"""Rendered top-view camera frames with ground truth, for the simulation loop and the tests, and
frames annotated with what a detector found (the vision node's debug image, figures).

Poses are given in the world frame and placed with a :class:`FloorCalibration`, so rendering and
detection meet in the same conversion. Effects: background gradient (lighting), Gaussian noise,
motion-like blur, brightness gain.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from iocs_vision.calibration import FloorCalibration


@dataclass(frozen=True)
class Look:
    """How a frame looks: noise sigma [grey levels], blur kernel [px, 0 = none], gain, gradient."""

    noise: float = 0.0
    blur: int = 0
    gain: float = 1.0
    gradient: float = 0.0  # brightness change across the frame [grey levels]
    background: int = 150


def render(poses: NDArray[np.float64], templates: list[NDArray[np.uint8]], calibration: FloorCalibration,
           size: tuple[int, int] = (640, 480), look: Look = Look(),
           rng: np.random.Generator | None = None,
           noise_field: NDArray[np.float32] | None = None) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """A grey frame (height, width) and the ground truth (N, 3): pixel u, v and image heading.

    ``templates[i]`` is drawn at ``poses[i]`` (x, y, yaw in the world frame), its +x axis along the
    heading. Rows of ``poses`` that are NaN are not drawn (a robot out of view). ``noise_field``
    (height, width), if given, is added instead of drawing fresh noise of ``look.noise`` (a camera
    node reuses a bank of noise images: drawing 0.5 Mpx of Gaussian noise costs ~10 ms).
    """
    width, height = size
    frame = _floor(width, height, float(look.background), float(look.gradient)).copy()
    truth = np.full((len(poses), 3), np.nan)
    for i, (pose, template) in enumerate(zip(poses, templates, strict=True)):
        if not np.all(np.isfinite(pose)):
            continue
        cu, cv_, heading = calibration.pose_to_pixels(pose)
        truth[i] = (cu, cv_, heading)
        _draw(frame, template, cu, cv_, heading)
    if look.gain != 1.0:
        frame *= np.float32(look.gain)
    if look.blur > 1:
        kernel = np.zeros((look.blur, look.blur), dtype=np.float32)
        kernel[look.blur // 2, :] = 1.0 / look.blur  # horizontal motion blur
        frame = cv2.filter2D(frame, -1, kernel)
    if noise_field is not None:
        frame += noise_field
    elif look.noise > 0:
        frame += (rng or np.random.default_rng()).normal(0.0, look.noise, frame.shape).astype(np.float32)
    return np.clip(frame, 0, 255, out=frame).astype(np.uint8), truth


@functools.lru_cache(maxsize=8)
def _floor(width: int, height: int, background: float, gradient: float) -> NDArray[np.float32]:
    """The empty floor: ``background`` grey plus a left-to-right lighting ``gradient`` (float32)."""
    u = np.linspace(0.0, 1.0, width, dtype=np.float32)[None, :]
    floor = np.full((height, width), background, dtype=np.float32) + np.float32(gradient) * (u - np.float32(0.5))
    floor.setflags(write=False)
    return floor


def _draw(frame: NDArray[np.float32], template: NDArray[np.uint8], cu: float, cv_: float, heading: float) -> None:
    """Blend ``template`` rotated by ``heading`` and centred at pixel (cu, cv_) into ``frame``, in place.

    Only the marker's bounding square is warped (a full-frame warp per marker costs ~1 ms)."""
    height, width = frame.shape
    s = template.shape[0]
    half = int(math.ceil(s * 0.75)) + 1  # > half the diagonal
    x0, y0 = int(math.floor(cu)) - half, int(math.floor(cv_)) - half
    box = 2 * half + 1
    if x0 >= width or y0 >= height or x0 + box <= 0 or y0 + box <= 0:
        return
    m = cv2.getRotationMatrix2D(((s - 1) / 2, (s - 1) / 2), math.degrees(heading), 1.0)
    m[:, 2] += (cu - x0 - (s - 1) / 2, cv_ - y0 - (s - 1) / 2)
    warped = cv2.warpAffine(template.astype(np.float32), m, (box, box), flags=cv2.INTER_LINEAR)
    mask = cv2.warpAffine(np.ones_like(template, dtype=np.float32), m, (box, box), flags=cv2.INTER_LINEAR)
    fx0, fy0 = max(x0, 0), max(y0, 0)
    fx1, fy1 = min(x0 + box, width), min(y0 + box, height)
    patch = frame[fy0:fy1, fx0:fx1]
    px, py = fx0 - x0, fy0 - y0
    w_, m_ = warped[py:py + fy1 - fy0, px:px + fx1 - fx0], mask[py:py + fy1 - fy0, px:px + fx1 - fx0]
    patch *= 1 - m_
    patch += w_


def annotate(frame: NDArray[np.uint8], detections: dict[int, Any], marker_px: int,
             expected: int = 0) -> NDArray[np.uint8]:
    """A BGR copy of a grey ``frame`` with every detection drawn: a circle around the marker, a line
    along its heading and its agent id; agents below ``expected`` that are missing are listed."""
    out = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR) if frame.ndim == 2 else frame.copy()
    radius = max(4, int(0.75 * marker_px))
    for agent, d in sorted(detections.items()):
        centre = (int(round(d.u)), int(round(d.v)))
        reach = 1.5 * radius
        tip = (int(round(d.u + reach * math.cos(d.heading))), int(round(d.v - reach * math.sin(d.heading))))
        cv2.circle(out, centre, radius, (0, 200, 0), 2, cv2.LINE_AA)
        cv2.line(out, centre, tip, (0, 200, 0), 2, cv2.LINE_AA)
        cv2.putText(out, str(agent), (centre[0] + radius, centre[1] - radius), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (0, 0, 255), 1, cv2.LINE_AA)
    missing = [i for i in range(expected) if i not in detections]
    if missing:
        cv2.putText(out, 'lost: ' + ' '.join(map(str, missing)), (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (0, 0, 255), 2, cv2.LINE_AA)
    return out
