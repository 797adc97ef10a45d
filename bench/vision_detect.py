#!/usr/bin/env python3
"""Marker detection on photographed 640x480 frames of the printed markers: found, errors, bias,
wrong identities and fps on one core, per marker size and condition, acquisition and tracking apart.

The frames and the scoring are ``iocs_vision.evaluation`` (the same as tests/iocs_vision/test_detect.py):
the PNGs of ``iocs-markers`` imaged like a camera would, at 20, 40, 80 and 120 px, random headings,
every frame a new scene. Acquisition: no prediction; tracking: predictions within a tenth of a
side of the truth (a tracker's previous pose). fps is CPU time of the detecting thread with
``cv2.setNumThreads(1)`` and numpy's BLAS on one thread (``OPENBLAS_NUM_THREADS=1``, set by the
script): one core, and less sensitive to a loaded machine than wall time. Every detector builds its
blurred templates first (``prepare()``, as the vision node does), so no condition pays for them.

    bench/vision_detect.py [--frames 64] [--sizes 20,40,80,120] [--compare-with GIT_REF] [--aruco]
    bench/vision_detect.py --snapshot docs/vision_frame.png
    bench/vision_detect.py --figure docs/vision_photographed.png

``--compare-with REF`` also runs the ORB detector of that commit (its detect.py and markers.py, read
with ``git show``) on the same frames, so old and new are measured in one run.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from iocs_vision.calibration import FloorCalibration
from iocs_vision.detect import ArucoDetector, OrbDetector
from iocs_vision.evaluation import CONDITIONS, Score, Trial, printed_markers, score_frames, trial_frames
from iocs_vision.markers import main as markers_main
from iocs_vision.markers import orb_template
from iocs_vision.render import Look, annotate, render

REPO = Path(__file__).resolve().parents[1]


@functools.lru_cache(maxsize=1)
def old_modules(ref: str) -> tuple[Any, Any]:
    """detect.py and markers.py of commit ``ref``, imported as package iocs_vision_old."""
    package = Path(tempfile.mkdtemp(prefix='iocs_vision_old_')) / 'iocs_vision_old'
    package.mkdir()
    (package / '__init__.py').write_text('')
    for name in ('detect', 'markers'):
        source = subprocess.run(['git', '-C', str(REPO), 'show', f'{ref}:src/iocs_vision/iocs_vision/{name}.py'],
                                check=True, capture_output=True, text=True).stdout
        (package / f'{name}.py').write_text(source.replace('iocs_vision.', 'iocs_vision_old.'))
    sys.path.insert(0, str(package.parent))
    try:
        return importlib.import_module('iocs_vision_old.detect'), importlib.import_module('iocs_vision_old.markers')
    finally:
        sys.path.pop(0)


def old_orb(ref: str, side: int, agents: int) -> Callable[..., Any]:
    """The ORB detector of commit ``ref`` for ``agents`` markers of ``side`` px (its own templates)."""
    detect, markers = old_modules(ref)
    try:
        return prepared(detect.OrbDetector(agents, side))
    except TypeError:  # before issue 13: OrbDetector(templates)
        return prepared(detect.OrbDetector([markers.orb_template(i, side) for i in range(agents)]))


def prepared(detector: Any) -> Callable[..., Any]:
    """``detector.detect`` after its ``prepare()`` (if it has one): the vision node builds the blurred
    templates before the first frame, and the first condition measured should not pay for them."""
    if hasattr(detector, 'prepare'):
        detector.prepare()
    return detector.detect


def one_core() -> None:
    """Run this script again with numpy's BLAS on one thread, unless it is already: OpenBLAS starts a
    thread per core for the detector's larger products, and on a busy machine their spinning made
    the detecting thread's CPU time several times what the work takes (a 135 x 900 x 24 product:
    430 us with two threads, 95 us with one)."""
    if os.environ.get('OPENBLAS_NUM_THREADS') != '1' or os.environ.get('OMP_NUM_THREADS') != '1':
        os.environ.update(OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
        os.execv(sys.executable, [sys.executable, *sys.argv])


def row(name: str, side: int, agents: int, condition: str, score: Score) -> str:
    s = score.summary()
    bias = max(abs(s[k]) for k in ('bias_u', 'bias_v', 'bias_x', 'bias_y'))
    return (f'| {name} | {side} | {agents} | {condition} | {s["found"]:.1%} | {s["position_p50"]:.3f} / '
            f'{s["position_p95"]:.3f} | {s["heading_p50"]:.4f} / {s["heading_p95"]:.4f} | {bias:.3f} '
            f'({s["bias_u"]:+.3f}, {s["bias_v"]:+.3f}; {s["bias_x"]:+.3f}, {s["bias_y"]:+.3f}) | '
            f'{score.wrong_marker} | {score.frames} | {s["fps"]:.0f} |')


def snapshot(path: str) -> None:
    """One annotated frame: six 30 px ORB markers (two touching), noise 8, blur 5, found without a prediction."""
    arena = FloorCalibration.for_arena(640, 480, 0.0025)
    templates = [orb_template(i, 30) for i in range(6)]
    poses = np.array([[0.40, 0.35, 0.3], [0.475, 0.36, 2.0], [1.0, 0.8, -2.0], [1.25, 0.3, 1.5], [0.5, 0.9, 3.0],
                      [1.4, 1.0, -0.7]])
    frame, _ = render(poses, templates, arena, look=Look(noise=8, blur=5, gradient=40), rng=np.random.default_rng(3))
    hits = OrbDetector(6, 30).detect(frame)
    cv2.imwrite(path, annotate(frame, hits, 30, len(templates)))
    print(f'wrote {path}: found {sorted(hits)}')


def figure(path: str) -> None:
    """Four photographed frames (20 px blurred, 40 px textured floor, 80 px uneven light, 120 px
    through the lens), acquired without a prediction, detections drawn."""
    with tempfile.TemporaryDirectory() as out:
        markers_main(['--agents', '6', '--size-mm', '50', '--output', out])
        prints = printed_markers(out, 'orb', 6, 50.0)
    tiles = []
    for side, condition in ((20, 'blur'), (40, 'texture'), (80, 'light'), (120, 'distortion')):
        agents = 6 if side <= 80 else 4
        frame, _ = next(trial_frames(Trial('orb', side, agents, CONDITIONS[condition], 1, seed=3), prints))
        hits = OrbDetector(agents, side).detect(frame)
        tile = annotate(frame, hits, side, agents)
        cv2.putText(tile, f'{side} px, {condition}: found {len(hits)}/{agents}', (8, 470), cv2.FONT_HERSHEY_SIMPLEX,
                    0.7, (255, 255, 255), 2, cv2.LINE_AA)
        tiles.append(tile)
    montage = np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:])])
    cv2.imwrite(path, cv2.resize(montage, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    print(f'wrote {path}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--frames', type=int, default=64, help='frames per size and condition')
    parser.add_argument('--sizes', default='20,40,80,120')
    parser.add_argument('--conditions', default=','.join(CONDITIONS))
    parser.add_argument('--compare-with', metavar='GIT_REF', help='also run the ORB detector of this commit')
    parser.add_argument('--aruco', action='store_true', help='also run ArUco on printed tags')
    parser.add_argument('--no-tracking', action='store_true')
    parser.add_argument('--snapshot', metavar='PNG', help='write one annotated frame instead')
    parser.add_argument('--figure', metavar='PNG', help='write four annotated photographed frames instead')
    args = parser.parse_args()
    if args.snapshot:
        snapshot(args.snapshot)
        return
    if args.figure:
        figure(args.figure)
        return
    one_core()
    cv2.setNumThreads(1)
    sizes = [int(s) for s in args.sizes.split(',')]
    conditions = args.conditions.split(',')
    with tempfile.TemporaryDirectory() as out:
        for kind in ('orb', 'aruco'):
            markers_main(['--agents', '6', '--size-mm', '50', '--kind', kind, '--output', out])
        prints = {kind: printed_markers(out, kind, 6, 50.0) for kind in ('orb', 'aruco')}
    print('Photographed 640x480 frames of the printed markers (iocs_vision.evaluation); every frame a new scene.')
    print('errors in px and rad; bias: largest |mean signed error| (image u, v; marker x, y) [px]; '
          'wrong: poses on another robot\'s marker; fps: CPU time of one thread (one core).\n')
    print('| detector | px | N | condition | found | position p50 / p95 | heading p50 / p95 | bias (u, v; x, y) '
          '| wrong | frames | fps |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    totals: dict[str, Score] = {}
    for side in sizes:
        agents = 6 if side <= 80 else 4
        detectors: list[tuple[str, Callable[..., Any], str]] = [('orb acquire', prepared(OrbDetector(agents, side)),
                                                                 'orb')]
        if not args.no_tracking:
            detectors.append(('orb track', prepared(OrbDetector(agents, side)), 'orb'))
        if args.compare_with:
            detectors.append((f'orb@{args.compare_with} acquire', old_orb(args.compare_with, side, agents), 'orb'))
            if not args.no_tracking:
                detectors.append((f'orb@{args.compare_with} track', old_orb(args.compare_with, side, agents), 'orb'))
        if args.aruco:
            detectors.append(('aruco', ArucoDetector(agents).detect, 'aruco'))
        for condition in conditions:
            trial = Trial('orb', side, agents, CONDITIONS[condition], args.frames, seed=13)
            frames = {kind: list(trial_frames(trial, prints[kind])) for kind in {k for _, _, k in detectors}}
            for name, detect, kind in detectors:
                score = score_frames(detect, frames[kind], side, track=name.endswith('track'))
                totals[name] = totals.get(name, Score()).merge(score)
                print(row(name, side, agents, condition, score), flush=True)
    print('\nAll sizes and conditions:\n')
    for name, score in totals.items():
        s = score.summary()
        print(f'- {name}: {score.frames} frames, {s["found"]:.2%} found, {score.wrong_marker} on another robot\'s '
              f'marker, {score.wrong_heading} with a wrong heading, {score.spurious} where no marker is; '
              f'median {s["position_p50"]:.3f} px, {s["heading_p50"]:.4f} rad; {s["fps"]:.0f} fps')
    if math.isnan(totals[next(iter(totals))].fps):
        sys.exit(1)


if __name__ == '__main__':
    main()
