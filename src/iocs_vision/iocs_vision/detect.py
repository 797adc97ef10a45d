"""Marker detectors, pure (no ROS): grey frame -> pixel pose of every agent that is seen.

Both detectors return ``{agent: Detection}`` with the centre ``(u, v)`` [px] and the image heading
(the marker's +x axis points along ``(cos a, -sin a)`` in the image); agents not found are absent,
never stale. :class:`OrbDetector` is the paper's method as measured in vision.md: ORB on templates
pre-scaled to their image size, Hamming kNN with a ratio test, a 4-DoF similarity fit (RANSAC)
template -> frame; it searches a region of interest around each predicted pixel pose and falls back
to the full frame to acquire or re-acquire. :class:`ArucoDetector` uses OpenCV's ArUco tags.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from iocs_vision.markers import ARUCO_DICTIONARY

Frame = NDArray[np.uint8]


@dataclass(frozen=True)
class Detection:
    u: float
    v: float
    heading: float  # image heading [rad]
    score: float  # inliers (ORB) or 1 (ArUco)


def check_frame(frame: object, size: tuple[int, int] | None = None) -> Frame:
    """A usable grey frame, or ValueError saying what is wrong with it."""
    if not isinstance(frame, np.ndarray) or frame.size == 0:
        raise ValueError('empty frame')
    if frame.ndim == 3 and frame.shape[2] in (3, 4):
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if frame.ndim != 2 or frame.dtype != np.uint8:
        raise ValueError(f'expected an 8-bit grey or BGR frame, got shape {frame.shape} dtype {frame.dtype}')
    if size is not None and (frame.shape[1], frame.shape[0]) != size:
        raise ValueError(f'frame is {frame.shape[1]}x{frame.shape[0]}, expected {size[0]}x{size[1]}')
    return frame


class OrbDetector:
    """ORB template matching with tracking.

    Args:
        templates: one grey template per agent, at the size the marker has in the image [px].
        roi: side of the tracking window around a predicted position [px].
        min_inliers: matches that must agree on the similarity fit.
    """

    def __init__(self, templates: list[Frame], roi: int = 120, min_inliers: int = 6, ratio: float = 0.8) -> None:
        self.orb = cv2.ORB_create(nfeatures=400, scaleFactor=1.2, nlevels=4, edgeThreshold=9, patchSize=9,
                                  fastThreshold=10)
        self.frame_orb = cv2.ORB_create(nfeatures=3000, scaleFactor=1.2, nlevels=4, edgeThreshold=9, patchSize=9,
                                        fastThreshold=10)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.roi = roi
        self.min_inliers = min_inliers
        self.ratio = ratio
        self.models = []
        for i, template in enumerate(templates):
            padded = cv2.copyMakeBorder(template, 12, 12, 12, 12, cv2.BORDER_CONSTANT, value=150)
            keypoints, descriptors = self.orb.detectAndCompute(padded, None)
            if descriptors is None or len(keypoints) < min_inliers:
                raise ValueError(f'template of agent {i} has too few ORB features ({len(keypoints)})')
            points = np.array([k.pt for k in keypoints], dtype=np.float32)
            centre = np.array([(padded.shape[1] - 1) / 2, (padded.shape[0] - 1) / 2], dtype=np.float32)
            self.models.append((points, descriptors, centre))

    def detect(self, frame: Frame, predictions: dict[int, tuple[float, float]] | None = None) -> dict[int, Detection]:
        """Every agent found; ``predictions`` (pixel centres) restrict the search to windows."""
        frame = check_frame(frame)
        found: dict[int, Detection] = {}
        todo = set(range(len(self.models)))
        if predictions:
            half = self.roi // 2
            for agent, (u, v) in predictions.items():
                if agent not in todo:
                    continue
                x0, y0 = int(max(0, u - half)), int(max(0, v - half))
                window = frame[y0:int(v + half), x0:int(u + half)]
                if window.shape[0] < 16 or window.shape[1] < 16:
                    continue
                kp, des = self.orb.detectAndCompute(window, None)
                hit = self._fit(agent, kp, des, (x0, y0))
                if hit is not None:
                    found[agent] = hit
                    todo.discard(agent)
        if todo:
            kp, des = self.frame_orb.detectAndCompute(frame, None)
            for agent in sorted(todo):
                hit = self._fit(agent, kp, des, (0, 0))
                if hit is not None:
                    found[agent] = hit
        return found

    def _fit(self, agent: int, keypoints: list, descriptors: NDArray | None,
             offset: tuple[int, int]) -> Detection | None:
        if descriptors is None or len(keypoints) < self.min_inliers:
            return None
        points, model_des, centre = self.models[agent]
        pairs = self.matcher.knnMatch(model_des, descriptors, k=2)
        good = [m for m, *rest in (p for p in pairs if p) if not rest or m.distance < self.ratio * rest[0].distance]
        if len(good) < self.min_inliers:
            return None
        src = points[[m.queryIdx for m in good]]
        dst = np.array([keypoints[m.trainIdx].pt for m in good], dtype=np.float32) + np.float32(offset)
        fit, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=2.0,
                                                   maxIters=500, confidence=0.995)
        if fit is None or inliers is None or int(inliers.sum()) < self.min_inliers:
            return None
        scale = math.hypot(fit[0, 0], fit[1, 0])
        if not 0.7 < scale < 1.4:
            return None
        u, v = fit @ np.array([centre[0], centre[1], 1.0])
        return Detection(float(u), float(v), -math.atan2(fit[1, 0], fit[0, 0]), float(inliers.sum()))


class ArucoDetector:
    """ArUco tags of DICT_4X4_50, id = agent, with sub-pixel corners."""

    def __init__(self, num_agents: int, pre_blur: bool = True) -> None:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY), params)
        self.num_agents = num_agents
        self.pre_blur = pre_blur

    def detect(self, frame: Frame, predictions: dict[int, tuple[float, float]] | None = None) -> dict[int, Detection]:
        frame = check_frame(frame)
        if self.pre_blur:
            frame = cv2.GaussianBlur(frame, (3, 3), 0)
        corners, ids, _ = self.detector.detectMarkers(frame)
        found = {}
        if ids is None:
            return found
        for quad, agent in zip(corners, ids.ravel(), strict=True):
            if not 0 <= agent < self.num_agents:
                continue
            c = quad.reshape(4, 2).astype(float)
            centre = c.mean(axis=0)
            forward = (c[1] + c[2]) / 2 - (c[0] + c[3]) / 2  # left edge -> right edge of the tag
            found[int(agent)] = Detection(float(centre[0]), float(centre[1]), math.atan2(-forward[1], forward[0]), 1.0)
        return found
