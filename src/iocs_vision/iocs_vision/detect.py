"""Marker detectors, pure (no ROS): grey frame -> pixel pose of every agent that is seen.

Both detectors return ``{agent: Detection}`` with the centre ``(u, v)`` [px, OpenCV's pixel-centre
convention] and the image heading (the marker's +x axis points along ``(cos a, -sin a)`` in the
image); agents not found are absent, never stale.

:class:`OrbDetector` is the paper's method (vision.md), made to hold at any marker size and never
to report a robot on another robot's marker:

1. Windows: around each predicted pixel pose (tracking), and around marker-like blobs for the
   others (acquisition; :func:`marker_candidates`: high local contrast on a smoother floor).
2. Scale: each window is resampled so that a marker of the expected side (``marker_px``, from the
   calibration) is ``CANONICAL`` px, and ORB runs with settings made for that size on templates of
   that size; keypoints from ORB's pyramid levels are mapped back with the half-pixel correction
   that OpenCV leaves out (:func:`keypoint_positions`).
3. Hamming kNN with a ratio test against every agent's template at once, a 4-DoF similarity fit
   (RANSAC) per agent, accepted only at a plausible scale. A candidate window of one marker is
   first searched without keypoints (centre near its middle, heading and identity from a blurred
   bank), which costs less and also finds small blurred markers that ORB has no keypoints for.
4. Refinement: the fit is refined by direct alignment of the template (inverse-compositional
   Gauss-Newton, similarity, normalised intensities), which gives sub-pixel centre and heading;
   under blur through a blur model with the floor's light it carries into the marker fitted too.
5. Identity: the aligned patch is compared (normalised cross-correlation) with every agent's
   template at all four quarter turns. It must match its own template at the fitted heading, well
   enough and clearly better than anything else; a hypothesis that matches another (agent, turn)
   clearly better is re-aligned as that one; anything in between is ambiguous and dropped. Two
   robots are never reported on the same marker.

:class:`ArucoDetector` uses OpenCV's ArUco tags behind the same interface.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from iocs_vision.markers import ARUCO_DICTIONARY, ORB_BORDER, orb_template

Frame = NDArray[np.uint8]

# A start of the search without keypoints: (coarse correlation, agent, quarter turn, (heading [rad], x, y [px]))
Start = tuple[float, int, int, tuple[float, float, float]]

CANONICAL = 40  # px: ORB, the templates and the alignment work on windows where a marker is this big


@dataclass(frozen=True)
class Detection:
    u: float
    v: float
    heading: float  # image heading [rad]
    score: float  # normalised cross-correlation with the template (ORB) or 1 (ArUco)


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


def marker_candidates(frame: Frame, marker_px: float, max_candidates: int = 24) -> list[tuple[int, int, int, int]]:
    """Windows ``(x0, y0, x1, y1)`` [px] of the frame that may hold markers, the most marker-like first.

    Local variance over a third of the marker side, thresholded well above the floor's (median)
    variance, on a frame reduced so that a marker is about 10 px (the cost does not grow with the
    marker); each connected blob of at least a quarter marker gives its bounding box grown by
    :func:`candidate_margin`. Blobs of about one marker's area come first, then larger ones (touching markers give
    one window holding both). Full-frame ORB spends its keypoints on the floor's noise; these
    windows let ORB look only where something is.
    """
    reduce = max(1, int(round(marker_px / 10)))
    small = frame if reduce == 1 else cv2.resize(frame, (frame.shape[1] // reduce, frame.shape[0] // reduce),
                                                 interpolation=cv2.INTER_AREA)
    side = marker_px / reduce
    k = max(3, int(round(side / 3)))
    mean = cv2.boxFilter(small, cv2.CV_32F, (k, k))
    variance = cv2.sqrBoxFilter(small, cv2.CV_32F, (k, k)) - mean * mean
    sample = variance[::2, ::2].ravel()
    threshold = max(200.0, 10.0 * float(np.partition(sample, sample.size // 2)[sample.size // 2]))
    mask = (variance > threshold).astype(np.uint8)
    count, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    min_area = (side / 2) ** 2
    one = (side + k) ** 2  # a single marker's blob: the marker grown by the variance window
    blobs = [(abs(math.log(st[cv2.CC_STAT_AREA] / one)), int(st[0]), int(st[1]), int(st[2]), int(st[3]))
             for st in stats[1:count] if st[cv2.CC_STAT_AREA] >= min_area]
    blobs.sort()
    height, width = frame.shape[:2]
    grow = candidate_margin(marker_px)
    return [(max(0, x * reduce - grow), max(0, y * reduce - grow), min(width, (x + w) * reduce + grow),
             min(height, (y + h) * reduce + grow)) for _fit, x, y, w, h in blobs[:max_candidates]]


def candidate_margin(marker_px: float) -> int:
    """Floor around a blob's bounding box in a candidate window [px]: ORB needs a border."""
    return int(marker_px // 4) + 6


def keypoint_positions(keypoints: list, image_size: tuple[int, int], scale_factor: float) -> NDArray[np.float64]:
    """Positions (n, 2) [px] of ORB keypoints in the image ORB ran on, with the pyramid mapped exactly.

    OpenCV reports a keypoint found at integer position p of pyramid level L (an image resized by
    1/s_L, rounded to whole pixels) as p * s_L; the same point in the full image is
    (p + 0.5) * (W / W_L) - 0.5 (resize maps pixel centres, not corners). Without this, keypoints
    of level L are biased by about -(s_L - 1) / 2 px on both axes.
    """
    width, height = image_size
    if not keypoints:
        return np.empty((0, 2))
    points = np.array([kp.pt for kp in keypoints], dtype=np.float64)
    levels = np.array([kp.octave & 0xFF for kp in keypoints])
    s = np.float32(scale_factor) ** levels.astype(np.float32)
    inv = np.float32(1.0) / s
    level_w = np.rint(np.float32(width) * inv).astype(np.float64)
    level_h = np.rint(np.float32(height) * inv).astype(np.float64)
    s = s.astype(np.float64)
    points[:, 0] = (points[:, 0] / s + 0.5) * (width / level_w) - 0.5
    points[:, 1] = (points[:, 1] / s + 0.5) * (height / level_h) - 0.5
    return points


# Blur models of the alignment when a sharp template does not fit (small markers, moving robots,
# defocus): (sigma along, sigma across, theta) [canonical px, template coordinates, theta modulo pi].
# The first ones are isotropic Gaussians (sigma along = across); the others are streaks, an even line
# along theta of the same deviation as a box (length sigma * sqrt(12)) softened by a Gaussian of 0.5 px
# across it (:func:`_blur_kernel`); index 0 is no blur. COARSE is the
# isotropic one that a search without keypoints aligns with first (a wide basin).
_BLUR_DIRECTIONS = 12
BLURS: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0), (1.5, 1.5, 0.0), (2.5, 2.5, 0.0)] + [
    (sigma, 0.5, math.pi * k / _BLUR_DIRECTIONS) for sigma in (1.2, 2.4, 3.6) for k in range(_BLUR_DIRECTIONS)]
COARSE = 2
_STREAKS = 3  # BLURS[_STREAKS:] are the directional ones


def _turned_blur(blur: int, turn: int) -> int:
    """The blur model ``blur`` as seen from a template turned by ``turn`` quarter turns."""
    if blur < _STREAKS or turn % 2 == 0:
        return blur
    group, k = divmod(blur - _STREAKS, _BLUR_DIRECTIONS)
    return _STREAKS + group * _BLUR_DIRECTIONS + (k + _BLUR_DIRECTIONS // 2) % _BLUR_DIRECTIONS


@functools.lru_cache(maxsize=64)
def _blur_kernel(blur: int) -> NDArray[np.float32]:
    along_sigma, across_sigma, theta = BLURS[blur]
    if blur < _STREAKS:
        half = int(math.ceil(3 * along_sigma))
        y, x = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float64)
        kernel = np.exp(-0.5 * (x * x + y * y) / along_sigma ** 2)
        return (kernel / kernel.sum()).astype(np.float32)
    # A streak: a camera moving at constant speed during the exposure images a point as a line of
    # even brightness (a box along theta of the same deviation), softened by across_sigma.
    length = along_sigma * math.sqrt(12.0)
    half = int(math.ceil(length / 2 + 3 * across_sigma)) + 1
    y, x = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float64)
    kernel = np.zeros_like(x)
    for t in np.linspace(-length / 2, length / 2, int(8 * length) + 1):
        px, py = x - t * math.cos(theta), y - t * math.sin(theta)
        kernel += np.exp(-0.5 * (px * px + py * py) / across_sigma ** 2)
    return (kernel / kernel.sum()).astype(np.float32)


def _rotation_warp(angle: float, cx: float, cy: float) -> NDArray[np.float64]:
    """The warp of a marker of the expected size at image heading ``angle`` centred at (cx, cy)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, s, cx], [-s, c, cy]])


# Template coordinates of a marker turned k quarter turns (np.rot90(template, k)): warp @ Q^k.
_QUARTER_TURNS = [np.linalg.matrix_power(np.array([[0.0, 1.0], [-1.0, 0.0]]), k) for k in range(4)]


def _normalised(patch: NDArray[np.float32], mask: NDArray[np.bool_]) -> NDArray[np.float64] | None:
    values = patch[mask].astype(np.float64)
    values -= values.mean()
    norm = float(np.linalg.norm(values))
    return values / norm if norm > 1e-6 else None


class OrbDetector:
    """ORB marker detection with scale normalisation, sub-pixel alignment and an identity check.

    Args:
        num_agents: templates 0 .. num_agents - 1 (iocs_vision.markers.orb_template).
        marker_px: the markers' expected side in the image [px] (calibration and marker size),
            20-120 px measured; markers 0.8-1.25 times as big are found.
        roi: side of the tracking window around a predicted position [marker sides].
        min_inliers: matches that must agree on the similarity fit.
        min_correlation: normalised cross-correlation of the aligned patch with its template that a
            detection must reach (correct ones score 0.8-0.99; the floor and half-seen markers less).
        min_margin: how much better the patch must match its own template at the fitted heading
            than any other agent's template or any other quarter turn.
        min_blurred_correlation: the correlation a match through a blur model (:data:`BLURS`)
            must reach: a smeared template also correlates with a marker half on the floor and
            with the printed marker of an agent not in the fleet (measured with the line-kernel
            streaks, foreign markers at 20-40 px in eight conditions, acquired and tracked: at
            most 0.848 over 30000 blur-model matches, at 20 px under a 6 px streak; correct
            matches through a blur model mostly 0.95-1.0, a few 0.79-0.89, which are lost).
    """

    _PAD = 12  # px of floor around a template, so that ORB finds keypoints at its edges
    _SCALES = (0.8, 1.25)  # plausible marker size / expected size
    _BLUR = 0.8  # px (canonical): least Gaussian blur of the alignment templates
    _CAMERA_BLUR = 0.5  # px (frame): a camera's own softness, which upsampled small markers show enlarged
    _REFINE_LEAD = 0.02  # a blur model refines a sharp match's pose if it correlates this much better
    # ... and is at least this long (deviation along it [canonical px]): the longest streaks, and the
    # widest isotropic model (COARSE, 2.5: a strong defocus), which passes too.
    _REFINE_SIGMA = 2.4
    _RIVAL_GAP = 0.35  # bank entries this close to a hypothesis's correlation are aligned as rivals
    _SEARCH_STEP = 0.08  # shifts of the search without keypoints [marker sides]
    _CENTRE_REACH = 0.3  # how far from a window's middle the search without keypoints looks [marker sides]

    def __init__(self, num_agents: int, marker_px: float, roi: float = 3.0, min_inliers: int = 5,
                 ratio: float = 0.8, min_correlation: float = 0.7, min_margin: float = 0.2,
                 min_blurred_correlation: float = 0.9,
                 template_features: int = 400, window_features: int = 80, levels: int = 4,
                 canonical: int = CANONICAL) -> None:
        if num_agents < 1:
            raise ValueError(f'need at least one agent, got {num_agents}')
        if not (math.isfinite(marker_px) and marker_px >= 12):
            raise ValueError(f'marker side must be at least 12 px, got {marker_px}')
        self.num_agents = num_agents
        self.marker_px = float(marker_px)
        self.side = canonical
        self.scale = canonical / self.marker_px  # frame px -> canonical px
        self.roi = roi
        self.min_inliers = min_inliers
        self.ratio = ratio
        self.min_correlation = min_correlation
        self.min_margin = min_margin
        self.min_blurred_correlation = max(min_blurred_correlation, min_correlation)
        self.scale_factor = 1.2
        self.template_features = template_features
        self.window_features = window_features
        self.orb = cv2.ORB_create(nfeatures=template_features, scaleFactor=self.scale_factor, nlevels=levels,
                                  edgeThreshold=9, patchSize=9, fastThreshold=10)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        # Detections dropped, by reason: ambiguous (identity not clear), conflict (two robots on one
        # marker), duplicate (one robot at two places).
        self.dropped: Counter[str] = Counter()
        self._banned: set[int] = set()
        side = canonical
        self.centre = (side - 1) / 2
        points, descriptors, owners = [], [], []
        templates = []
        blur = math.hypot(self._BLUR, self._CAMERA_BLUR * self.scale)
        self._template_sigma = blur
        for agent in range(num_agents):
            template = orb_template(agent, side)
            padded = cv2.copyMakeBorder(template, self._PAD, self._PAD, self._PAD, self._PAD, cv2.BORDER_CONSTANT,
                                        value=150)
            keypoints, des = self.orb.detectAndCompute(padded, None)
            if des is None or len(keypoints) < min_inliers:
                raise ValueError(f'template of agent {agent} has too few ORB features')
            # Template keypoints relative to the marker's centre.
            points.append((keypoint_positions(keypoints, padded.shape[::-1], self.scale_factor)
                           - (self._PAD + self.centre)).astype(np.float32))
            descriptors.append(des)
            owners.append(np.full(len(keypoints), agent))
            templates.append(cv2.GaussianBlur(template.astype(np.float32), (0, 0), blur))
        self.model_points = np.vstack(points)
        if not len(self.model_points):
            raise ValueError('no template features')
        self.model_descriptors = np.vstack(descriptors)
        self.model_owner = np.concatenate(owners)
        ends = np.cumsum([len(o) for o in owners])
        self.model_rows = [slice(int(end - len(o)), int(end)) for o, end in zip(owners, ends, strict=True)]
        # Alignment on the template's interior (its outer pixel ring mixes with the floor).
        self.mask = np.zeros((side, side), dtype=bool)
        self.mask[1:-1, 1:-1] = True
        ys, xs = np.nonzero(self.mask)
        self._xs, self._ys = xs - self.centre, ys - self.centre
        self.templates = templates
        self.aligners = [self._aligner(t) for t in templates]
        # Identity bank: every agent at every quarter turn (np.rot90: a quarter turn counter-clockwise),
        # compared on the cell grid only: the black frame, common to all, would only raise every score.
        grid = int(math.floor(ORB_BORDER * side)) + 1
        self.identity_mask = np.zeros((side, side), dtype=bool)
        self.identity_mask[grid:side - grid, grid:side - grid] = True
        bank = []
        for template in templates:
            for turn in range(4):
                vector = _normalised(np.rot90(template, turn), self.identity_mask)
                bank.append(vector if vector is not None else np.zeros(int(self.identity_mask.sum())))
        self.bank = np.array(bank)
        self._blurred: dict[tuple[int, int], tuple[tuple, NDArray[np.float64], tuple]] = {}
        self._blurred_banks: dict[int, NDArray[np.float64]] = {}
        self._blurred_raw: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}  # rows, bleed
        self._bleeds: dict[int, NDArray[np.float32]] = {}
        self._bleed_terms: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self._own_blurred: dict[int, NDArray[np.float64]] = {}
        # Rotation-invariant markers: each template at every heading, averaged inside the inscribed
        # circle (outside it: that mean, so it adds nothing to the correlation). They find a marker's
        # centre where ORB finds no keypoints (small markers under blur). One per agent: the mean of
        # all agents correlates poorly with a marker whose middle cells are mostly black (agents 1
        # and 2: its peak fell on the window's edge for 55 of the 77 misses of 20 px under blur).
        yy, xx = np.mgrid[0:side, 0:side] - self.centre
        disc = xx * xx + yy * yy <= (0.5 * side - 1) ** 2
        rotation_free = []
        for template in templates:
            mean_template = np.zeros((side, side), dtype=np.float64)
            for angle in range(0, 360, 5):
                turn = cv2.getRotationMatrix2D((self.centre, self.centre), angle, 1.0)
                mean_template += cv2.warpAffine(template, turn, (side, side), flags=cv2.INTER_LINEAR,
                                                borderMode=cv2.BORDER_REPLICATE)
            mean_template[~disc] = mean_template[disc].mean()
            rotation_free.append(mean_template.astype(np.float32))
        self.rotation_free = rotation_free
        # The search without keypoints compares with the coarse bank (blurred by 2.5 px) on every
        # other identity pixel: a quarter of the pixels, and nothing the blur leaves is lost.
        coarse_mask = self.identity_mask.copy()
        coarse_mask[1::2, :] = False
        coarse_mask[:, 1::2] = False
        rows = [_normalised(self._blurred_template(agent, COARSE, turn), coarse_mask)
                for agent in range(num_agents) for turn in range(4)]
        self._coarse_columns = np.array([r if r is not None else np.zeros(int(coarse_mask.sum())) for r in rows],
                                        dtype=np.float32).T.copy()
        coarse_y, coarse_x = np.nonzero(coarse_mask)
        # Starts of the search without keypoints: headings 6 degrees apart (a quarter turn: the bank
        # holds the other three) at a 3 x 3 grid of shifts [canonical px] around a centre known to a
        # few px; and where each start puts the identity pixels (remap maps, without the centre).
        step = self._SEARCH_STEP * side
        starts = [(dx * step, dy * step, angle) for dx in (0, -1, 1) for dy in (0, -1, 1)
                  for angle in np.radians(np.arange(0.0, 90.0, 6.0))]
        self._starts = tuple(np.array(column) for column in zip(*starts, strict=True))
        dx, dy, angles = (c[:, None] for c in self._starts)
        px, py = coarse_x - self.centre, coarse_y - self.centre
        self._start_maps = ((np.cos(angles) * px + np.sin(angles) * py + dx).astype(np.float32),
                            (-np.sin(angles) * px + np.cos(angles) * py + dy).astype(np.float32))

    def _aligner(self, template: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
        """Precomputed inverse-compositional Gauss-Newton terms of one template (interior pixels)."""
        return self._aligner_of(*self._steepest(template))

    def _steepest(self, template: NDArray[np.float32]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """A template's steepest-descent images of the similarity (interior pixels x 4, before
        intensity normalisation) and its interior values; both linear in the template."""
        gy, gx = np.gradient(template.astype(np.float64))
        gx, gy = gx[self.mask], gy[self.mask]
        x, y = self._xs, self._ys
        # Similarity warp [[1 + p0, -p1, p2], [p1, 1 + p0, p3]]: its Jacobian at p = 0.
        return np.column_stack([gx * x + gy * y, gy * x - gx * y, gx, gy]), template[self.mask].astype(np.float64)

    def _aligner_of(self, steepest: NDArray[np.float64], values: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
        """The terms of :meth:`_aligner` from :meth:`_steepest`'s."""
        mean, std = values.mean(), values.std()
        tn = (values - mean) / std
        steepest = steepest / std
        descent = np.linalg.solve(steepest.T @ steepest, steepest.T)
        # One product per step: rows of H^-1 J^T and a row of ones (the patch's sum); with the
        # patch's mean m and deviation s, a step is (H^-1 J^T v - m H^-1 J^T 1) / s - H^-1 J^T tn.
        rows = np.vstack([descent, np.ones(len(tn))]).astype(np.float32)
        return rows, np.concatenate([descent.sum(axis=1), descent @ tn])

    def detect(self, frame: Frame, predictions: Mapping[int, tuple[float, float]] | None = None
               ) -> dict[int, Detection]:
        """Every agent found; ``predictions`` (pixel centres) are searched first, in windows."""
        frame = check_frame(frame)
        accepted: dict[int, Detection] = {}
        self._banned: set[int] = set()  # agents seen at two places in this frame
        if predictions:
            half = self.roi * self.marker_px / 2
            for agent, (u, v) in predictions.items():
                if agent in accepted or agent in self._banned or not 0 <= agent < self.num_agents:
                    continue
                if not (math.isfinite(u) and math.isfinite(v)):
                    continue
                window = (int(max(0, u - half)), int(max(0, v - half)), int(min(frame.shape[1], u + half + 1)),
                          int(min(frame.shape[0], v + half + 1)))
                self._search(frame, window, accepted, only=agent)
        if len(accepted) < self.num_agents:
            margin = 2 * candidate_margin(self.marker_px)
            for x0, y0, x1, y1 in marker_candidates(frame, self.marker_px):
                if len(accepted) == self.num_agents:
                    break
                single = max(x1 - x0, y1 - y0) - margin <= 2.1 * self.marker_px  # the blob of one marker
                if single and any(x0 <= d.u < x1 and y0 <= d.v < y1 for d in accepted.values()):
                    continue  # the blob of a marker found already
                self._search(frame, (x0, y0, x1, y1), accepted, single=single)
        return accepted

    def _search(self, frame: Frame, window: tuple[int, int, int, int], accepted: dict[int, Detection],
                only: int | None = None, single: bool = False) -> None:
        """Find markers in one window of the frame and add them to ``accepted``; ``single``: the
        window holds at most one marker (stop at the first one found)."""
        x0, y0, x1, y1 = window
        width, height = x1 - x0, y1 - y0
        if width < 8 or height < 8:
            return
        out_w, out_h = max(8, int(round(width * self.scale))), max(8, int(round(height * self.scale)))
        crop = frame[y0:y1, x0:x1]
        interpolation = cv2.INTER_AREA if self.scale < 1 else cv2.INTER_LINEAR
        canonical = cv2.resize(crop, (out_w, out_h), interpolation=interpolation)
        # canonical pixel c <-> frame pixel x0 + (c + 0.5) * r - 0.5 (resize maps pixel centres)
        to_frame = (width / out_w, height / out_h, x0, y0)
        image = canonical.astype(np.float32)
        # A candidate window of one marker is searched without keypoints first: the marker is near
        # its middle (the blob's), and that search costs less than ORB's keypoints, matching and fits.
        # Around a prediction (a tenth of a side off, in a window three sides wide) ORB comes first:
        # there the search without keypoints missed the middle a third of the time and cost twice ORB.
        if single and only is None and self._search_without_keypoints(image, to_frame, accepted, only):
            return
        # Keypoints in proportion to the window's area (ORB keeps the strongest): about
        # ``window_features`` per marker-sized window, the rest would be the floor's noise.
        self.orb.setMaxFeatures(int(max(self.window_features,
                                        self.window_features * out_w * out_h / (2.2 * self.side) ** 2)))
        keypoints, descriptors = self.orb.detectAndCompute(canonical, None)
        if not self._match_keypoints(image, keypoints, descriptors, to_frame, accepted, only, single) and (
                only is not None):
            self._search_without_keypoints(image, to_frame, accepted, only)

    def _match_keypoints(self, image: NDArray[np.float32], keypoints: list, descriptors: NDArray | None,
                         to_frame: tuple[float, float, int, int], accepted: dict[int, Detection], only: int | None,
                         single: bool) -> bool:
        """ORB hypotheses of one window, verified; True if a marker was accepted."""
        if descriptors is None or len(keypoints) < self.min_inliers:
            return False
        out_w, out_h = image.shape[1], image.shape[0]
        found = False
        points = keypoint_positions(keypoints, (out_w, out_h), self.scale_factor)
        # For every template keypoint its two nearest window keypoints; the ratio test is among
        # the window's keypoints, as with one template at a time.
        rows = self.model_rows[only] if only is not None else slice(None)
        distance, nearest = cv2.batchDistance(self.model_descriptors[rows], descriptors, -1,
                                              normType=cv2.NORM_HAMMING, K=min(2, len(keypoints)))
        if distance.shape[1] == 2:
            good = distance[:, 0] < self.ratio * distance[:, 1]
        else:
            good = np.ones(len(distance), dtype=bool)
        query = np.flatnonzero(good) + (rows.start if only is not None else 0)
        train = nearest[good, 0]
        owners = self.model_owner[query]
        counts = np.bincount(owners, minlength=self.num_agents)
        for agent in np.argsort(-counts, kind='stable'):
            if counts[agent] < self.min_inliers:
                break
            if only is not None and agent != only:
                continue
            chosen = owners == agent
            src = self.model_points[query[chosen]]
            dst = points[train[chosen]].astype(np.float32)
            fit, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=2.0,
                                                       maxIters=200, confidence=0.99)
            if fit is None or inliers is None or int(inliers.sum()) < self.min_inliers:
                continue
            if not self._SCALES[0] < math.hypot(fit[0, 0], fit[1, 0]) < self._SCALES[1]:
                continue
            if self._verify(image, int(agent), fit.astype(np.float64), to_frame, accepted):
                found = True
                if single or only is not None:
                    break
        return found

    def _search_without_keypoints(self, image: NDArray[np.float32], to_frame: tuple[float, float, int, int],
                                  accepted: dict[int, Detection], only: int | None) -> bool:
        """A window of one marker without usable keypoints: its centre near the window's middle (else
        where an agent's rotation-invariant template peaks), its heading and identity from the coarse
        identity bank at headings 6 degrees apart, then the same alignment and identity check as an
        ORB hypothesis."""
        side = self.side
        if image.shape[0] < side + 2 or image.shape[1] < side + 2:
            return False
        step = self._SEARCH_STEP * side
        agents = list(range(self.num_agents)) if only is None else [only]
        # Centres: first the window's own (a candidate window is a blob's box grown evenly, a tracking
        # window is centred on the prediction: median 0.6 px off at 20 px under blur), for every agent;
        # if that gives no marker, where each agent's rotation-invariant template peaks (better where
        # the blob is cut or grown by the floor), for that agent.
        middle = ((image.shape[1] - 1) / 2, (image.shape[0] - 1) / 2)
        if self._verify_best(image, self._coarse_candidates(image, agents, *middle), to_frame, accepted):
            return True
        centres: list[tuple[float, float, list[int]]] = []
        for agent in agents:
            peak = self._rotation_free_centre(image, agent)
            if peak is None or math.hypot(peak[0] - middle[0], peak[1] - middle[1]) <= step:
                continue
            near = [c for c in centres if math.hypot(peak[0] - c[0], peak[1] - c[1]) <= step]
            if not near:
                centres.append((*peak, [agent]))
            else:
                near[0][2].append(agent)  # peaks of several agents at one place: one set of starts
        candidates = [start for cx, cy, group in centres for start in self._coarse_candidates(image, group, cx, cy)]
        return bool(candidates) and self._verify_best(image, candidates, to_frame, accepted)

    def _verify_best(self, image: NDArray[np.float32], candidates: list[Start], to_frame: tuple[float, float, int, int],
                     accepted: dict[int, Detection]) -> bool:
        """Align and verify the best few starts of the search without keypoints (under blur the
        first one is often a look-alike); True at the first marker accepted."""
        candidates = sorted(candidates, key=lambda c: -c[0])
        for score, agent, turn, pose in candidates[:3]:
            if score < 0.5 * self.min_correlation:
                break
            start = _rotation_warp(*pose)
            warp = np.hstack([start[:, :2] @ _QUARTER_TURNS[turn], start[:, 2:]])
            coarse = self._align(image, agent, warp, COARSE)
            if self._verify(image, agent, warp if coarse is None else coarse[0], to_frame, accepted):
                return True
        return False

    def _coarse_candidates(self, image: NDArray[np.float32], agents: list[int], cx: float, cy: float) -> list[Start]:
        """(score, agent, turn, (heading, x, y)) of each agent's best start at each quarter turn: the
        identity pixels at every start of :attr:`_starts` around (cx, cy) [canonical px], correlated
        with the coarse bank."""
        (map_x, map_y), (dx, dy, angles) = self._start_maps, self._starts
        # All the patches in one remap: the identity pixels of each start, rotated and shifted.
        samples = cv2.remap(image, map_x + np.float32(cx), map_y + np.float32(cy), cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
        columns = [4 * agent + turn for agent in agents for turn in range(4)]
        # The bank's rows have zero mean: a row's product with a sample is that with the sample's
        # deviation from its mean, so only the samples' norms are needed (float32: a start, not a score).
        dots = samples @ self._coarse_columns[:, columns]
        count = samples.shape[1]
        sums = samples.sum(axis=1, dtype=np.float64)
        variance = np.einsum('ij,ij->i', samples, samples, dtype=np.float64) - sums * sums / count
        table = np.where(variance[:, None] > 1e-3 * count, dots / np.sqrt(np.maximum(variance, 1e-9))[:, None], -1.0)
        best_start = np.argmax(table, axis=0)
        return [(float(table[k, j]), agents[j // 4], j % 4, (float(angles[k]), cx + float(dx[k]), cy + float(dy[k])))
                for j, k in enumerate(best_start.tolist())]

    def _rotation_free_centre(self, image: NDArray[np.float32], agent: int) -> tuple[float, float] | None:
        """Where ``agent``'s rotation-invariant template correlates best with ``image`` [canonical px,
        sub-pixel] within ``_CENTRE_REACH`` of the window's middle (a window of one marker holds it
        near there; farther, the template's best fit is the floor at the window's edge), or None if
        nothing there looks like a marker's centre."""
        height, width = image.shape
        reach = self._CENTRE_REACH * self.side + self.centre
        mx, my = (width - 1) / 2, (height - 1) / 2
        x0, y0 = max(0, int(math.floor(mx - reach)) - 1), max(0, int(math.floor(my - reach)) - 1)
        x1, y1 = min(width, int(math.ceil(mx + reach)) + 2), min(height, int(math.ceil(my + reach)) + 2)
        if x1 - x0 < self.side or y1 - y0 < self.side:
            return None
        response = cv2.matchTemplate(image[y0:y1, x0:x1], self.rotation_free[agent], cv2.TM_CCOEFF_NORMED)
        _, peak, _, (px, py) = cv2.minMaxLoc(response)
        if peak < 0.1:  # no marker-like centre at all (the bank and the alignment check the rest)
            return None
        cx, cy = float(px + x0) + self.centre, float(py + y0) + self.centre
        if 0 < px < response.shape[1] - 1 and 0 < py < response.shape[0] - 1:  # sub-pixel: parabola through 3
            left, mid, right = (float(r) for r in response[py, px - 1:px + 2])
            if left - 2 * mid + right < 0:
                cx += 0.5 * (left - right) / (left - 2 * mid + right)
            up, down = float(response[py - 1, px]), float(response[py + 1, px])
            if up - 2 * mid + down < 0:
                cy += 0.5 * (up - down) / (up - 2 * mid + down)
        return cx, cy

    def _patch_map(self, warp: NDArray[np.float64]) -> NDArray[np.float64]:
        """warpAffine's map (template pixel -> image) of a warp from centred template coordinates."""
        m = warp.copy()
        m[:, 2] -= self.centre * (warp[:, 0] + warp[:, 1])
        return m

    def _verify(self, image: NDArray[np.float32], agent: int, warp: NDArray[np.float64],
                to_frame: tuple[float, float, int, int], accepted: dict[int, Detection]) -> bool:
        """Identify the hypothesis and add it as a detection (or count why it was dropped)."""
        identified = self.identify(image, agent, warp)
        if identified is None:
            return False
        agent, warp, score, runner_up = identified
        if score < self.min_correlation:
            return False
        if score - runner_up < self.min_margin:
            self.dropped['ambiguous'] += 1
            return False
        return self._accept(agent, warp, score, to_frame, accepted)

    def identify(self, image: NDArray[np.float32], agent: int, warp: NDArray[np.float64]
                 ) -> tuple[int, NDArray[np.float64], float, float] | None:
        """Which marker a hypothesis (``agent``'s template at ``warp``, centred template
        coordinates -> ``image``) is: (agent, aligned warp, its correlation, the best correlation
        of anything else), or None if it does not align.

        The hypothesis is aligned and its patch compared with the whole bank (every agent at every
        quarter turn). Each entry that comes within ``_RIVAL_GAP`` of it is aligned too, so
        that the comparison is fair (an alignment raises the score of the template it optimises);
        the best aligned entry is the answer, the next one its runner-up. A hypothesis that does
        not reach ``min_correlation`` is tried once more against templates smeared by the motion
        blur that fits it best (:data:`BLURS`), every template and rival alike; that match counts
        only from ``min_blurred_correlation``. A sharp match that a blur model fits clearly better
        keeps its identity (decided sharp) and takes its pose from that model (:meth:`_refined`).
        """
        sharp = self._identify(image, agent, warp, 0)
        if sharp is not None and sharp[2] >= self.min_correlation:
            return self._refined(image, sharp)
        fallback = None if sharp is None else sharp[:4]
        start = warp if sharp is None or sharp[0] != agent else sharp[1]
        blur = self._fitting_blur(image, agent, start, vector=None if sharp is None or sharp[0] != agent else sharp[4])
        if blur == 0:
            return fallback
        blurred = self._identify(image, agent, start, blur)
        if blurred is None or blurred[2] < self.min_blurred_correlation or (
                sharp is not None and blurred[2] <= sharp[2]):
            return fallback
        return blurred[:4]

    def _identify(self, image: NDArray[np.float32], agent: int, warp: NDArray[np.float64], blur: int
                  ) -> tuple[int, NDArray[np.float64], float, float, NDArray[np.float64]] | None:
        """:meth:`identify` through one blur model (0: sharp), and the winner's normalised identity pixels."""
        aligned = self._align(image, agent, warp, blur)
        if aligned is None:
            return None
        warp, patch, floor = aligned
        vector = _normalised(patch, self.identity_mask)
        if vector is None:
            return None
        bank = self._floor_bank(blur, floor)
        scores = bank @ vector
        own = 4 * agent
        results = {own: (agent, warp, float(scores[own]), vector)}
        order = np.argsort(-scores)
        for entry in order[:4]:
            entry = int(entry)
            if entry == own or scores[entry] < scores[own] - self._RIVAL_GAP:
                continue
            rival, turn = divmod(entry, 4)
            start = np.hstack([warp[:, :2] @ _QUARTER_TURNS[turn], warp[:, 2:]])
            rival_blur = _turned_blur(blur, turn)
            rival_aligned = self._align(image, rival, start, rival_blur)
            if rival_aligned is None:
                results[entry] = (rival, start, float(scores[entry]), None)
                continue
            rival_vector = _normalised(rival_aligned[1], self.identity_mask)
            rival_row = self._floor_bank(rival_blur, rival_aligned[2], 4 * rival)[0]
            score = float(rival_row @ rival_vector) if rival_vector is not None else -1.0
            results[entry] = (rival, rival_aligned[0], score, rival_vector)
        ranked = sorted(results.values(), key=lambda r: -r[2])
        winner = ranked[0]
        others = [r[2] for r in ranked[1:]]
        # Entries not re-aligned keep their raw score (all below the hypothesis by the gap).
        unaligned = [float(scores[k]) for k in range(len(scores)) if k not in results]
        runner_up = max(others + unaligned) if others or unaligned else -1.0
        return winner[0], winner[1], winner[2], runner_up, winner[3]

    def _refined(self, image: NDArray[np.float32],
                 identified: tuple[int, NDArray[np.float64], float, float, NDArray[np.float64] | None]
                 ) -> tuple[int, NDArray[np.float64], float, float]:
        """A sharp identification with its pose from the blur model that fits it clearly better, if any.

        A 20 px marker under a 6 px streak still matches its sharp template (0.7-0.9) but that
        template leaves out the streak and the floor's light it carries in: its centre was 0.16 px
        off (median) and 0.06-0.14 px biased along the marker's x; through the fitted blur 0.02 px.
        The identity and its scores stay those of the sharp check; the blurred pose is taken only
        if it stays near and its patch still tells its own template clearly from every other.
        """
        agent, warp, score, runner_up, vector = identified
        blur = self._fitting_blur(image, agent, warp, lead=self._REFINE_LEAD, vector=vector)
        if BLURS[blur][0] < self._REFINE_SIGMA:  # a short blur moves the centre by < 0.01 px (40 px, 6 px streak)
            return agent, warp, score, runner_up
        aligned = self._align(image, agent, warp, blur)
        if aligned is None:
            return agent, warp, score, runner_up
        refined, patch, floor = aligned
        vector = _normalised(patch, self.identity_mask)
        if vector is None:
            return agent, warp, score, runner_up
        # The pose moved (correct refinements at 20 px under the streak: up to 0.07 side, 0.05 rad):
        # the patch at the new pose must still match its own template through the blur better than
        # at the sharp pose, and clearly better than any other (agent, turn) of that blurred bank.
        scores = self._floor_bank(blur, floor) @ vector
        own = 4 * agent
        if float(scores[own]) <= score or float(scores[own]) - float(np.delete(scores, own).max()) < self.min_margin:
            return agent, warp, score, runner_up
        moved = math.hypot(refined[0, 2] - warp[0, 2], refined[1, 2] - warp[1, 2])
        turned = abs(math.remainder(math.atan2(refined[1, 0], refined[0, 0]) - math.atan2(warp[1, 0], warp[0, 0]),
                                    2 * math.pi))
        if moved > 0.1 * self.side or turned > 0.1:  # another optimum, not a refinement
            return agent, warp, score, runner_up
        return agent, refined, score, runner_up

    def _fitting_blur(self, image: NDArray[np.float32], agent: int, warp: NDArray[np.float64], lead: float = 0.0,
                      vector: NDArray[np.float64] | None = None) -> int:
        """The blur model (index in BLURS, 0 = none) under which ``agent``'s template
        at ``warp`` correlates best with the image; 0 unless it beats the sharp template by ``lead``.
        ``vector``: the normalised identity pixels of the patch at ``warp``, if known already."""
        if vector is None:
            patch = cv2.warpAffine(image, self._patch_map(warp), (self.side, self.side),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
            vector = _normalised(patch, self.identity_mask)
        if vector is None:
            return 0
        scores = self._fitting_blur_rows(agent) @ vector
        best = int(np.argmax(scores))
        return best if scores[best] >= scores[0] + lead else 0

    def _fitting_blur_rows(self, agent: int) -> NDArray[np.float64]:
        """``agent``'s bank row (no turn) through every blur model, 0 = none."""
        if agent not in self._own_blurred:
            rows = [self.bank[4 * agent]] + [self._blurred_bank(b)[4 * agent] for b in range(1, len(BLURS))]
            self._own_blurred[agent] = np.array(rows)
        return self._own_blurred[agent]

    def prepare(self) -> None:
        """Build every blurred template and bank now (else the first blurry frame pays for them: about a
        second of one core, long enough for a lock-step camera run on a loaded machine to look stalled)."""
        for blur in range(1, len(BLURS)):
            self._blurred_bank(blur)
            self._bleed_steepest(blur)
            for agent in range(self.num_agents):
                self._blurred_model(agent, blur)
        for agent in range(self.num_agents):
            self._fitting_blur_rows(agent)

    def _blurred_template(self, agent: int, blur: int, turn: int = 0) -> NDArray[np.float32]:
        """``agent``'s template turned ``turn`` quarter turns, seen through ``blur`` on a floor of ink
        (the floor's own light is :meth:`_floor_bleed`)."""
        template = self.templates[agent] if turn == 0 else np.ascontiguousarray(np.rot90(self.templates[agent], turn))
        return cv2.filter2D(template, -1, _blur_kernel(blur), borderType=cv2.BORDER_CONSTANT)

    def _floor_bleed(self, blur: int) -> NDArray[np.float32]:
        """What a floor of level 1 around the marker adds inside it through ``blur`` and the
        templates' own softness (side x side): under a 6 px streak at 20 px the floor reaches 6
        canonical px into the marker; a template that leaves it out is pulled off centre along the
        marker's x (whose front column differs from its back) by 0.1-0.2 px."""
        if blur not in self._bleeds:
            kernel = _blur_kernel(blur)
            pad = kernel.shape[0] // 2 + int(math.ceil(3 * self._template_sigma)) + 2
            outside = np.ones((self.side + 2 * pad, self.side + 2 * pad), dtype=np.float32)
            outside[pad:pad + self.side, pad:pad + self.side] = 0.0
            soft = cv2.GaussianBlur(outside, (0, 0), self._template_sigma, borderType=cv2.BORDER_REPLICATE)
            bleed = cv2.filter2D(soft, -1, kernel, borderType=cv2.BORDER_REPLICATE)
            self._bleeds[blur] = np.ascontiguousarray(bleed[pad:pad + self.side, pad:pad + self.side])
        return self._bleeds[blur]

    def _blurred_model(self, agent: int, blur: int) -> tuple[tuple, NDArray[np.float64], tuple]:
        """``agent``'s template through ``blur``: its aligner, the least-squares fit (3 x interior
        pixels) of an aligned patch as gain, floor and offset (``patch ~ g T + h bleed + o``), and
        :meth:`_steepest` of the template (float32, to add the floor's)."""
        key = (agent, blur)
        if key not in self._blurred:
            template = self._blurred_template(agent, blur)
            inner = slice(1, self.side - 1)
            basis = np.column_stack([template[inner, inner].ravel(), self._floor_bleed(blur)[inner, inner].ravel(),
                                     np.ones((self.side - 2) ** 2)]).astype(np.float64)
            steepest, values = self._steepest(template)
            self._blurred[key] = (self._aligner_of(steepest, values), np.linalg.pinv(basis),
                                  (steepest.astype(np.float32), values.astype(np.float32)))
        return self._blurred[key]

    def _bleed_steepest(self, blur: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`_steepest` of :meth:`_floor_bleed` (the same for every agent)."""
        if blur not in self._bleed_terms:
            self._bleed_terms[blur] = self._steepest(self._floor_bleed(blur))
        return self._bleed_terms[blur]

    def _blurred_bank(self, blur: int) -> NDArray[np.float64]:
        """The identity bank seen through motion blur ``blur`` (in the patch's coordinates), floor of ink."""
        return self._floor_bank(blur, 0.0)

    def _floor_bank(self, blur: int, floor: float, entry: int | None = None) -> NDArray[np.float64]:
        """The identity bank through ``blur`` on a floor of ``floor`` (template grey levels: ink 0,
        paper 255), or only its row ``entry`` (1 x pixels); the sharp bank for blur 0."""
        if blur == 0:
            return self.bank if entry is None else self.bank[entry:entry + 1]
        if blur not in self._blurred_raw:
            rows = [self._blurred_template(agent, blur, turn)[self.identity_mask].astype(np.float64)
                    for agent in range(self.num_agents) for turn in range(4)]
            self._blurred_raw[blur] = (np.array(rows), self._floor_bleed(blur)[self.identity_mask].astype(np.float64))
        if floor == 0.0 and blur in self._blurred_banks:
            bank = self._blurred_banks[blur]
            return bank if entry is None else bank[entry:entry + 1]
        raw, bleed = self._blurred_raw[blur]
        raw = (raw if entry is None else raw[entry:entry + 1]) + floor * bleed
        raw -= raw.mean(axis=1, keepdims=True)
        norms = np.linalg.norm(raw, axis=1, keepdims=True)
        bank = np.where(norms > 1e-6, raw / np.maximum(norms, 1e-6), 0.0)
        if floor == 0.0 and entry is None:
            self._blurred_banks[blur] = bank
        return bank

    def _align(self, image: NDArray[np.float32], agent: int, warp: NDArray[np.float64], blur: int = 0,
               iterations: int = 10) -> tuple[NDArray[np.float64], NDArray[np.float32], float] | None:
        """Inverse-compositional Gauss-Newton alignment of ``agent``'s template (a similarity from
        centred template coordinates to ``image``, as the paper's 4-DoF fit; an affine warp would
        take a motion blur for a stretch), intensities normalised each step.

        Through a blur model the floor's light that the blur carries into the marker is fitted too
        (after a first alignment on a floor of ink, then aligned again with it).

        Returns the warp, the image patch warped into the template and the floor level [template
        grey levels, 0 for blur 0], or None if the alignment leaves the plausible scales.
        """
        if blur == 0:
            aligned = self._gauss_newton(image, self.aligners[agent], warp, iterations)
            return None if aligned is None else (*aligned, 0.0)
        aligner, fit, (steepest, values) = self._blurred_model(agent, blur)
        aligned = self._gauss_newton(image, aligner, warp, iterations)
        if aligned is None:
            return None
        gain, level, _offset = fit @ aligned[1][1:-1, 1:-1].ravel().astype(np.float64)
        if gain <= 1e-6:
            return (*aligned, 0.0)
        floor = float(np.clip(level / gain, 0.0, 400.0))
        # The template with the floor is T + floor * bleed: its steepest images add up the same way.
        bleed_steepest, bleed_values = self._bleed_steepest(blur)
        floored = self._gauss_newton(image, self._aligner_of(steepest + floor * bleed_steepest,
                                                             values + floor * bleed_values), aligned[0], iterations)
        return None if floored is None else (*floored, floor)

    def _gauss_newton(self, image: NDArray[np.float32], aligner: tuple[NDArray[np.float32], NDArray[np.float64]],
                      warp: NDArray[np.float64], iterations: int
                      ) -> tuple[NDArray[np.float64], NDArray[np.float32]] | None:
        """The alignment of :meth:`_align` with one template's precomputed terms: (warp, patch) or None."""
        # warpAffine writes into ``patch`` (and ``values``, its view) only if the image is float32 too;
        # of any other type it would allocate a new patch and every step would see the first one.
        assert image.dtype == np.float32, image.dtype
        rows, constants = aligner
        o0, o1, o2, o3, t0_, t1_, t2_, t3_ = constants.tolist()
        count = rows.shape[1]
        side = self.side
        c = self.centre
        a, b, e = (float(x) for x in warp[0])
        d_, f_, g = (float(x) for x in warp[1])  # warp = [[a, b, e], [d_, f_, g]]
        # Each step warps the interior only (template pixels 1 .. side - 2: its origin is pixel 1).
        inner = (side - 2, side - 2)
        m = np.empty((2, 3))
        patch = np.empty(inner, dtype=np.float32)
        values = patch.reshape(-1)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        for _ in range(iterations):
            m[0, 0], m[0, 1], m[0, 2] = a, b, e - (c - 1.0) * (a + b)
            m[1, 0], m[1, 1], m[1, 2] = d_, f_, g - (c - 1.0) * (d_ + f_)
            cv2.warpAffine(image, m, inner, dst=patch, flags=flags, borderMode=cv2.BORDER_REPLICATE)
            q0, q1, q2, q3, total = (rows @ values).tolist()
            mean = total / count
            variance = float(values @ values) / count - mean * mean
            if variance < 1e-6:
                return None
            scale = 1.0 / math.sqrt(variance)
            p0, p1 = (q0 - mean * o0) * scale - t0_, (q1 - mean * o1) * scale - t1_
            p2, p3 = (q2 - mean * o2) * scale - t2_, (q3 - mean * o3) * scale - t3_
            # w <- w o step^-1, step = [[1 + p0, -p1, p2], [p1, 1 + p0, p3]] (a similarity)
            alpha, beta = 1.0 + p0, p1
            norm = alpha * alpha + beta * beta
            i00, i01, i10, i11 = alpha / norm, beta / norm, -beta / norm, alpha / norm
            t0, t1 = -(i00 * p2 + i01 * p3), -(i10 * p2 + i11 * p3)
            a, b, e = a * i00 + b * i10, a * i01 + b * i11, a * t0 + b * t1 + e
            d_, f_, g = d_ * i00 + f_ * i10, d_ * i01 + f_ * i11, d_ * t0 + f_ * t1 + g
            if abs(p2) + abs(p3) < 5e-3 and abs(p0) + abs(p1) < 5e-4:
                break  # steps of < 0.005 px
        if not self._SCALES[0] < math.sqrt(abs(a * f_ - b * d_)) < self._SCALES[1]:
            return None
        m = np.array([[a, b, e - c * (a + b)], [d_, f_, g - c * (d_ + f_)]])
        patch = cv2.warpAffine(image, m, (side, side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE)
        return np.array([[a, b, e], [d_, f_, g]]), patch

    def _accept(self, agent: int, warp: NDArray[np.float64], score: float, to_frame: tuple[float, float, int, int],
                accepted: dict[int, Detection]) -> bool:
        rx, ry, x0, y0 = to_frame
        u = x0 + (warp[0, 2] + 0.5) * rx - 0.5
        v = y0 + (warp[1, 2] + 0.5) * ry - 0.5
        # Heading: mean of the directions of the marker's x axis and of its y axis turned back (shear-free).
        ax = math.atan2(-warp[1, 0] * ry, warp[0, 0] * rx)
        ay = math.atan2(warp[0, 1] * rx, warp[1, 1] * ry)
        heading = ax + 0.5 * math.remainder(ay - ax, 2 * math.pi)
        heading = math.remainder(heading, 2 * math.pi)
        hit = Detection(float(u), float(v), heading, score)
        if agent in self._banned:
            return False
        near = 0.7 * self.marker_px
        previous = accepted.get(agent)
        if previous is not None and math.hypot(previous.u - hit.u, previous.v - hit.v) >= near:
            # One robot at two places: one of them is another marker (or a spare print); neither is sent.
            self.dropped['duplicate'] += 1
            del accepted[agent]
            self._banned.add(agent)
            return False
        for other, seen in list(accepted.items()):
            if other != agent and math.hypot(seen.u - hit.u, seen.v - hit.v) < near:
                # Two robots on one marker: at most one is right; keep a clear winner, else neither.
                self.dropped['conflict'] += 1
                if seen.score >= score + self.min_margin:
                    return False
                del accepted[other]
                if score < seen.score + self.min_margin:
                    return False
        if previous is None or previous.score < score:
            accepted[agent] = hit
        return True


class ArucoDetector:
    """ArUco tags of DICT_4X4_50, id = agent, with sub-pixel corners."""

    def __init__(self, num_agents: int, pre_blur: bool = True) -> None:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self.detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY), params)
        self.num_agents = num_agents
        self.pre_blur = pre_blur
        self.dropped: Counter[str] = Counter()  # tags seen twice in one frame (duplicate)

    def detect(self, frame: Frame, predictions: Mapping[int, tuple[float, float]] | None = None
               ) -> dict[int, Detection]:
        frame = check_frame(frame)
        if self.pre_blur:
            frame = cv2.GaussianBlur(frame, (3, 3), 0)
        corners, ids, _ = self.detector.detectMarkers(frame)
        found: dict[int, Detection] = {}
        if ids is None:
            return found
        seen = Counter(int(i) for i in ids.ravel())
        for quad, agent in zip(corners, ids.ravel(), strict=True):
            agent = int(agent)
            if not 0 <= agent < self.num_agents:
                continue
            if seen[agent] > 1:  # one tag id twice: which one is the robot is unknown
                self.dropped['duplicate'] += 1
                continue
            c = quad.reshape(4, 2).astype(float)
            centre = c.mean(axis=0)
            forward = (c[1] + c[2]) / 2 - (c[0] + c[3]) / 2  # left edge -> right edge of the tag
            found[agent] = Detection(float(centre[0]), float(centre[1]), math.atan2(-forward[1], forward[0]), 1.0)
        return found
