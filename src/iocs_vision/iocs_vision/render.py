"""Rendered top-view camera frames with ground truth, for the simulation loop and the tests.

Poses are given in the world frame and placed with a :class:`FloorCalibration`, so rendering and
detection meet in the same conversion. Effects: background gradient (lighting), Gaussian noise,
motion-like blur, brightness gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
           rng: np.random.Generator | None = None) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """A grey frame (height, width) and the ground truth (N, 3): pixel u, v and image heading.

    ``templates[i]`` is drawn at ``poses[i]`` (x, y, yaw in the world frame), its +x axis along the
    heading. Rows of ``poses`` that are NaN are not drawn (a robot out of view).
    """
    width, height = size
    u = np.linspace(0.0, 1.0, width)[None, :]
    frame = np.full((height, width), float(look.background)) + look.gradient * (u - 0.5)
    truth = np.full((len(poses), 3), np.nan)
    for i, (pose, template) in enumerate(zip(poses, templates, strict=True)):
        if not np.all(np.isfinite(pose)):
            continue
        cu, cv_, heading = calibration.pose_to_pixels(pose)
        truth[i] = (cu, cv_, heading)
        s = template.shape[0]
        m = cv2.getRotationMatrix2D(((s - 1) / 2, (s - 1) / 2), math.degrees(heading), 1.0)
        m[:, 2] += (cu - (s - 1) / 2, cv_ - (s - 1) / 2)
        warped = cv2.warpAffine(template.astype(np.float32), m, (width, height), flags=cv2.INTER_LINEAR)
        mask = cv2.warpAffine(np.ones_like(template, dtype=np.float32), m, (width, height), flags=cv2.INTER_LINEAR)
        frame = frame * (1 - mask) + warped
    frame *= look.gain
    if look.blur > 1:
        kernel = np.zeros((look.blur, look.blur), dtype=np.float32)
        kernel[look.blur // 2, :] = 1.0 / look.blur  # horizontal motion blur
        frame = cv2.filter2D(frame, -1, kernel)
    if look.noise > 0:
        frame = frame + (rng or np.random.default_rng()).normal(0.0, look.noise, frame.shape)
    return np.clip(frame, 0, 255).astype(np.uint8), truth
