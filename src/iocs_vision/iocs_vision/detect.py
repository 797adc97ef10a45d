"""Marker detectors, pure (no ROS): grey frame -> pixel pose of every agent that is seen.

Both detectors return ``{agent: Detection}`` with the centre ``(u, v)`` [px] and the image heading
(the marker's +x axis points along ``(cos a, -sin a)`` in the image); agents not found are absent,
never stale. :class:`OrbDetector` is the paper's method as measured in vision.md: ORB on templates
pre-scaled to their image size, Hamming kNN with a ratio test, a 4-DoF similarity fit (RANSAC)
template -> frame; it searches a region of interest around each predicted pixel pose, and acquires
or re-acquires the others in windows around marker-like blobs (:func:`marker_candidates`: a marker is
a patch of high local contrast on a smoother floor). :class:`ArucoDetector` uses OpenCV's ArUco tags.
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


def marker_candidates(frame: Frame, marker_px: int, max_candidates: int = 16) -> list[tuple[int, int, int, int]]:
    """Windows ``(x0, y0, x1, y1)`` [px] of the frame that may hold markers, largest blob first.

    Local variance over a third of the marker side, thresholded well above the floor's (median)
    variance; each connected blob of at least a quarter marker gives its bounding box grown by half a
    marker. Touching markers give one window holding both. Full-frame ORB spends its keypoints on
    the floor's noise and found 64-83 % of 6 markers (bench/vision_detect.py); these windows let the
    tracker's ORB look only where something is.
    """
    f = frame.astype(np.float32)
    k = max(3, marker_px // 3)
    mean = cv2.boxFilter(f, -1, (k, k))
    variance = cv2.boxFilter(f * f, -1, (k, k)) - mean * mean
    threshold = max(200.0, 10.0 * float(np.median(variance[::4, ::4])))
    mask = (variance > threshold).astype(np.uint8)
    count, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    min_area = (marker_px // 2) ** 2
    blobs = sorted((int(st[cv2.CC_STAT_AREA]), int(st[0]), int(st[1]), int(st[2]), int(st[3]))
                   for st in stats[1:count] if st[cv2.CC_STAT_AREA] >= min_area)[::-1]
    height, width = frame.shape[:2]
    grow = marker_px // 2 + 4
    return [(max(0, x - grow), max(0, y - grow), min(width, x + w + grow), min(height, y + h + grow))
            for _area, x, y, w, h in blobs[:max_candidates]]


class OrbDetector:
    """ORB template matching with tracking.

    Args:
        templates: one grey template per agent, at the size the marker has in the image [px].
        roi: side of the tracking window around a predicted position [px].
        min_inliers: matches that must agree on the similarity fit.
        min_correlation: normalised cross-correlation between the template and the frame at the
            fitted pose that a fit must reach (rejects fits to the floor's noise or a wrong marker;
            correct fits score 0.7-0.95 under moderate noise and blur).
    """

    _PAD = 12  # px of floor around a template, so that ORB finds keypoints at its edges

    def __init__(self, templates: list[Frame], roi: int = 120, min_inliers: int = 4, ratio: float = 0.8,
                 min_correlation: float = 0.5) -> None:
        self.orb = cv2.ORB_create(nfeatures=400, scaleFactor=1.2, nlevels=4, edgeThreshold=9, patchSize=9,
                                  fastThreshold=10)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.roi = roi
        self.min_inliers = min_inliers
        self.ratio = ratio
        self.min_correlation = min_correlation
        self.templates = [np.asarray(t, dtype=np.uint8) for t in templates]
        self.models = []
        self.marker_px = max(t.shape[0] for t in templates) if templates else 0
        for i, template in enumerate(templates):
            pad = self._PAD
            padded = cv2.copyMakeBorder(template, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=150)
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
                hit = self._fit(frame, agent, kp, des, (x0, y0))
                if hit is not None:
                    found[agent] = hit
                    todo.discard(agent)
        if todo:
            taken = [(d.u, d.v) for d in found.values()]
            for x0, y0, x1, y1 in marker_candidates(frame, self.marker_px):
                if not todo:
                    break
                single = max(x1 - x0, y1 - y0) <= 2.5 * self.marker_px
                if single and any(x0 <= u < x1 and y0 <= v < y1 for u, v in taken):
                    continue  # the blob of a marker found already
                kp, des = self.orb.detectAndCompute(frame[y0:y1, x0:x1], None)
                for agent in sorted(todo):
                    hit = self._fit(frame, agent, kp, des, (x0, y0))
                    if hit is not None:
                        found[agent] = hit
                        taken.append((hit.u, hit.v))
                        todo.discard(agent)
        return found

    def _fit(self, frame: Frame, agent: int, keypoints: list, descriptors: NDArray | None,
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
        if not 0.8 < scale < 1.25:  # templates are pre-scaled to the markers' image size
            return None
        if self._correlation(frame, agent, fit) < self.min_correlation:
            return None
        u, v = fit @ np.array([centre[0], centre[1], 1.0])
        return Detection(float(u), float(v), -math.atan2(fit[1, 0], fit[0, 0]), float(inliers.sum()))

    def _correlation(self, frame: Frame, agent: int, fit: NDArray) -> float:
        """Normalised cross-correlation of the template with the frame resampled at the fit."""
        template = self.templates[agent]
        side = template.shape[0]
        to_frame = fit.astype(np.float64).copy()
        to_frame[:, 2] += to_frame[:, :2] @ np.array([self._PAD, self._PAD], dtype=np.float64)  # unpadded coords
        seen = cv2.warpAffine(frame, to_frame, (template.shape[1], side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE)
        return float(cv2.matchTemplate(seen, template, cv2.TM_CCOEFF_NORMED)[0, 0])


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
