"""Marker images: one distinct, asymmetric textured template per agent (ORB) or an ArUco tag.

``iocs-markers --agents 6 --size-mm 50 --output markers/`` writes printable PNGs (300 dpi) with
the robot's forward direction marked; glue each centred on its robot, arrow along the heading.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

ARUCO_DICTIONARY = cv2.aruco.DICT_4X4_50
GRID = 6  # cells per side of an ORB template


def orb_template(agent: int, size: int) -> NDArray[np.uint8]:
    """A size x size grey image: black frame, a random cell grid seeded by ``agent``, and a solid
    block at the front (+x, right) edge so that no rotation of it looks like itself."""
    if size < 12:
        raise ValueError(f'marker size must be at least 12 px, got {size}')
    rng = np.random.default_rng(1000 + agent)
    cells = rng.integers(0, 2, size=(GRID, GRID)).astype(np.uint8) * 255
    cells[:, -1] = 0  # the front column is black: the heading cue
    cells[GRID // 2, -1] = 255
    inner = cv2.resize(cells, (size - 2 * max(1, size // 10),) * 2, interpolation=cv2.INTER_NEAREST)
    out = np.zeros((size, size), dtype=np.uint8)
    border = (size - inner.shape[0]) // 2
    out[border:border + inner.shape[0], border:border + inner.shape[1]] = inner
    return out


def aruco_template(agent: int, size: int) -> NDArray[np.uint8]:
    """The ArUco tag of ``agent`` (DICT_4X4_50), size x size, on white (a quiet zone of half a cell or more).

    The tag's 6 cells are a whole number of pixels each: with uneven cells (e.g. 22 px for 6 cells
    at size 30) tag 0 was not detected at all at axis-aligned headings.
    """
    dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY)
    inner = (size // 7) * 6
    tag = cv2.aruco.generateImageMarker(dictionary, agent, inner)
    out = np.full((size, size), 255, dtype=np.uint8)
    off = (size - inner) // 2
    out[off:off + inner, off:off + inner] = tag
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='iocs-markers', description=__doc__)
    parser.add_argument('--agents', type=int, required=True)
    parser.add_argument('--size-mm', type=float, default=50.0, help='printed marker side [mm]')
    parser.add_argument('--kind', choices=('orb', 'aruco'), default='orb')
    parser.add_argument('--output', default='markers')
    args = parser.parse_args(argv)
    if not 1 <= args.agents <= 50:
        print('iocs-markers: --agents must be 1..50', file=sys.stderr)
        return 2
    px = int(round(args.size_mm / 25.4 * 300))
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(args.agents):
        image = orb_template(i, px) if args.kind == 'orb' else aruco_template(i, px)
        sheet = np.full((px + 120, px + 80), 255, dtype=np.uint8)
        sheet[40:40 + px, 40:40 + px] = image
        cv2.arrowedLine(sheet, (40 + px // 4, px + 80), (40 + 3 * px // 4, px + 80), 0, 4, tipLength=0.2)
        cv2.putText(sheet, f'agent {i} ({args.size_mm:g} mm, forward ->)', (40, px + 110), cv2.FONT_HERSHEY_SIMPLEX,
                    0.8, 0, 2)
        cv2.imwrite(str(out / f'agent_{i}_{args.kind}.png'), sheet)
    print(f'wrote {args.agents} {args.kind} markers of {args.size_mm:g} mm to {out}/')
    return 0


if __name__ == '__main__':
    sys.exit(main())
