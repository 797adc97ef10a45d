#!/usr/bin/env python3
"""Marker detection on rendered 640x480 frames with ground truth: rate, errors, fps (one core).

For ORB and ArUco, 4 and 6 markers of 40 px and of 30 px (an e-puck's 74 mm body at 2.5 mm/px), at
several noise and blur levels; ORB is measured both tracking (window around the previous pose) and
acquiring (no prediction: windows around marker-like blobs). ``--snapshot PNG`` writes one annotated
frame instead (docs/vision_frame.png).
"""

from __future__ import annotations

import itertools
import math
import sys
import time

import cv2
import numpy as np

from iocs_vision.calibration import FloorCalibration
from iocs_vision.detect import ArucoDetector, OrbDetector
from iocs_vision.markers import aruco_template, orb_template
from iocs_vision.render import Look, annotate, render

ARENA = FloorCalibration.for_arena(640, 480, 0.0025)
MPP = 0.0025


def scenes(n: int, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    while len(out) < count:
        poses = np.column_stack([rng.uniform(0.15, 1.45, n), rng.uniform(0.15, 1.05, n),
                                 rng.uniform(-math.pi, math.pi, n)])
        if min(np.hypot(*(poses[i, :2] - poses[j, :2])) for i in range(n) for j in range(i)) > 0.16:
            out.append(poses)
    return out


def snapshot(path: str) -> None:
    """One annotated frame: six 30 px ORB markers (two touching), noise 8, blur 5, found without a prediction."""
    templates = [orb_template(i, 30) for i in range(6)]
    poses = np.array([[0.40, 0.35, 0.3], [0.475, 0.36, 2.0], [1.0, 0.8, -2.0], [1.25, 0.3, 1.5], [0.5, 0.9, 3.0],
                      [1.4, 1.0, -0.7]])
    frame, _ = render(poses, templates, ARENA, look=Look(noise=8, blur=5, gradient=40), rng=np.random.default_rng(3))
    hits = OrbDetector(templates).detect(frame)
    cv2.imwrite(path, annotate(frame, hits, 30, len(templates)))
    print(f'wrote {path}: found {sorted(hits)}')


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == '--snapshot':
        snapshot(sys.argv[2])
        return
    cv2.setNumThreads(1)
    print('detector       px  N  noise blur  found   pos p50/p95 [px] ([mm])   heading p50/p95 [rad]   fps')
    variants = (('orb', True), ('orb', False), ('aruco', False))
    for (kind, track), side, n in itertools.product(variants, (40, 30), (4, 6)):
        templates = [orb_template(i, side) if kind == 'orb' else aruco_template(i, side) for i in range(n)]
        detector = OrbDetector(templates) if kind == 'orb' else ArucoDetector(n)
        for noise, blur in ((0, 0), (4, 0), (8, 5), (15, 9)):
            rng = np.random.default_rng(7)
            pos, head, found, total, spent = [], [], 0, 0, 0.0
            for poses in scenes(n, 40, rng):
                frame, truth = render(poses, templates, ARENA, look=Look(noise=noise, blur=blur, gradient=40),
                                      rng=rng)
                predictions = {i: (truth[i, 0] + 3, truth[i, 1] - 3) for i in range(n)} if track else None
                start = time.perf_counter()
                hits = detector.detect(frame, predictions)
                spent += time.perf_counter() - start
                for i in range(n):
                    total += 1
                    if i in hits:
                        found += 1
                        pos.append(math.hypot(hits[i].u - truth[i, 0], hits[i].v - truth[i, 1]))
                        head.append(abs(math.remainder(hits[i].heading - truth[i, 2], 2 * math.pi)))
            name = f'{kind}{" track" if track else (" acquire" if kind == "orb" else "")}'
            p50, p95 = (np.percentile(pos, 50), np.percentile(pos, 95)) if pos else (math.nan, math.nan)
            h50, h95 = (np.percentile(head, 50), np.percentile(head, 95)) if head else (math.nan, math.nan)
            print(f'{name:14s} {side:2d} {n:2d} {noise:5d} {blur:4d}  {found / total:6.1%}  {p50:5.2f}/{p95:5.2f} '
                  f'({p50 * MPP * 1e3:4.1f}/{p95 * MPP * 1e3:4.1f})     {h50:.4f}/{h95:.4f}        '
                  f'{40 / spent:5.0f}')


if __name__ == '__main__':
    main()
