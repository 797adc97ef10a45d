"""Marker images: one distinct, asymmetric cell pattern per agent (ORB) or an ArUco tag, and the
printable sheets of ``iocs-markers``.

Each marker is defined once, as a continuous pattern on its square (fractions of the side, x to
the robot's front, y to its right as printed), and every image of it is that pattern sampled with
exact pixel coverage (:func:`area_sample`): a pixel on a cell edge gets the mean of what it covers,
as a camera sees it. So the detector's templates at any size and the printed sheets are the same
marker, centred on the image's centre ``((side - 1) / 2, (side - 1) / 2)`` in OpenCV's pixel-centre
convention, with no rounding of cell edges.

- ORB: black square; a 6 x 6 grid of black/white cells (seeded by the agent) in its inner 8/10;
  the front (+x) column is black except its middle cell, so no rotation of it looks like itself.
- ArUco (DICT_4X4_50, id = agent): the 6 x 6-cell tag (its black border included) centred on a
  white square with a quiet zone of half a cell on each side (the tag spans 6/7 of the side).

``iocs-markers --agents 6 --size-mm 50 --output markers/`` writes one PNG per agent carrying its
resolution (pHYs), so it prints at the asked size, and one PDF of A4 pages with all of them at that
size. The printed square is the marker (quiet zone included); the arrow, label and cut marks lie
outside it. Glue each centred on its robot, arrow along the robot's forward direction.
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

ARUCO_DICTIONARY = cv2.aruco.DICT_4X4_50
GRID = 6  # cells per side of an ORB pattern and of an ArUco tag (4 x 4 bits + border)
ORB_BORDER = 0.1  # ORB: black frame around the cell grid [fraction of the side]
ARUCO_QUIET = 1.0 / 14.0  # ArUco: white quiet zone around the tag [fraction of the side], half a cell
DEFAULT_DPI = 300
MM_PER_INCH = 25.4


def orb_cells(agent: int) -> NDArray[np.uint8]:
    """The GRID x GRID pattern of an agent's ORB marker: 1 white, 0 black (row 0 at the marker's left)."""
    rng = np.random.default_rng(1000 + agent)
    cells = rng.integers(0, 2, size=(GRID, GRID)).astype(np.uint8)
    cells[:, -1] = 0  # the front column is black: the heading cue
    cells[GRID // 2, -1] = 1
    return cells


def aruco_cells(agent: int) -> NDArray[np.uint8]:
    """The GRID x GRID cells of ArUco tag ``agent`` of DICT_4X4_50 (border included): 1 white, 0 black."""
    dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY)
    if not 0 <= agent < dictionary.bytesList.shape[0]:
        raise ValueError(f'ArUco DICT_4X4_50 has ids 0..{dictionary.bytesList.shape[0] - 1}, got {agent}')
    return (cv2.aruco.generateImageMarker(dictionary, agent, GRID, borderBits=1) > 127).astype(np.uint8)


def area_sample(cells: NDArray[np.uint8], side: int, margin: float, background: float) -> NDArray[np.float64]:
    """A side x side image [0, 255] of a square whose cell grid spans ``[margin, 1 - margin]`` of
    it (fractions of the side) on ``background``: each pixel is the mean over the area it covers.

    Pixel p covers [p, p + 1) (corner origin); coverage is separable, so the image is A C A^T with
    A[p, c] the length of pixel p inside cell column c.
    """
    if side < 1:
        raise ValueError(f'marker side must be at least 1 px, got {side}')
    n = cells.shape[0]
    edges = (margin + (1.0 - 2.0 * margin) * np.arange(n + 1) / n) * side
    pixels = np.arange(side + 1, dtype=float)
    overlap = np.clip(np.minimum(pixels[1:, None], edges[None, 1:]) - np.maximum(pixels[:-1, None], edges[None, :-1]),
                      0.0, None)
    values = cells.astype(float) * 255.0 - background
    return background + overlap @ values @ overlap.T


def orb_template(agent: int, size: int) -> NDArray[np.uint8]:
    """The ORB marker of ``agent`` as a size x size grey image (see the module docstring)."""
    if size < 12:
        raise ValueError(f'marker size must be at least 12 px, got {size}')
    return _to_uint8(area_sample(orb_cells(agent), size, ORB_BORDER, 0.0))


def aruco_template(agent: int, size: int) -> NDArray[np.uint8]:
    """The ArUco marker of ``agent`` (DICT_4X4_50) as a size x size grey image, tag centred exactly."""
    if size < 7:
        raise ValueError(f'marker size must be at least 7 px, got {size}')
    return _to_uint8(area_sample(aruco_cells(agent), size, ARUCO_QUIET, 255.0))


def marker_image(kind: str, agent: int, size: int) -> NDArray[np.uint8]:
    """``orb_template`` or ``aruco_template`` by name."""
    if kind == 'orb':
        return orb_template(agent, size)
    if kind == 'aruco':
        return aruco_template(agent, size)
    raise ValueError(f'marker kind must be orb or aruco, got {kind!r}')


def _to_uint8(image: NDArray[np.float64]) -> NDArray[np.uint8]:
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def print_side_px(kind: str, size_mm: float, dpi: float = DEFAULT_DPI) -> int:
    """The printed side [px] near ``size_mm`` at ``dpi`` on which every cell edge falls on a pixel
    edge (a multiple of 30 px for ORB, 14 px for ArUco), so the printed image is exactly two-tone."""
    if not (math.isfinite(size_mm) and size_mm > 0 and math.isfinite(dpi) and dpi > 0):
        raise ValueError(f'size and dpi must be positive, got {size_mm} mm at {dpi} dpi')
    step = 30 if kind == 'orb' else 14
    return max(step, int(round(size_mm / MM_PER_INCH * dpi / step)) * step)


@dataclass(frozen=True)
class Sheet:
    """A printable marker: ``image`` (grey, white paper) with the marker square at
    ``image[top:top + side, left:left + side]``, printed at ``pixels_per_metre``."""

    image: NDArray[np.uint8]
    left: int
    top: int
    side: int
    pixels_per_metre: float

    @property
    def marker(self) -> NDArray[np.uint8]:
        """The marker square as printed (quiet zone included)."""
        return self.image[self.top:self.top + self.side, self.left:self.left + self.side]


def marker_sheet(kind: str, agent: int, size_mm: float, dpi: float = DEFAULT_DPI) -> Sheet:
    """The sheet of one marker: the square of exactly ``size_mm`` (at the resolution the sheet
    carries), cut marks at its corners, a forward arrow and a label below; nothing printed
    closer than ``gap`` (3 mm) to the square."""
    side = print_side_px(kind, size_mm, dpi)
    per_mm = side / size_mm  # the resolution the sheet carries: the square is exactly size_mm
    gap = int(math.ceil(3.0 * per_mm))
    mark = int(math.ceil(5.0 * per_mm))
    line = max(2, int(round(0.3 * per_mm)))
    arrow_h = max(8, int(round(0.25 * side)))
    text_scale = max(0.5, per_mm / 12.0)
    text_h = int(round(30 * text_scale))
    margin = gap + line + mark + gap  # paper beyond the cut marks
    left = top = margin
    width = side + 2 * margin
    height = top + side + gap + arrow_h + gap + text_h + margin
    sheet = np.full((height, width), 255, dtype=np.uint8)
    sheet[top:top + side, left:left + side] = marker_image(kind, agent, side)
    right, bottom = left + side - 1, top + side - 1
    for x, y, dx, dy in ((left, top, -1, -1), (right, top, 1, -1), (left, bottom, -1, 1), (right, bottom, 1, 1)):
        # Cut marks: each edge's extension, starting ``gap`` beyond the corner.
        start, end = gap + line, gap + line + mark
        cv2.line(sheet, (x + dx * start, y), (x + dx * end, y), 0, line)
        cv2.line(sheet, (x, y + dy * start), (x, y + dy * end), 0, line)
    y0 = bottom + gap + line
    mid = y0 + arrow_h // 2
    tip_x, tail_x = left + (3 * side) // 4, left + side // 4
    head = max(4, arrow_h // 2 - line)
    cv2.line(sheet, (tail_x, mid), (tip_x - head // 2, mid), 0, line)
    triangle = np.array([[tip_x, mid], [tip_x - head, mid - head], [tip_x - head, mid + head]], dtype=np.int32)
    cv2.fillConvexPoly(sheet, triangle, 0)
    label = f'agent {agent}  {kind}  {size_mm:g} mm  forward ->'
    (text_w, _), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, text_scale, 1)
    if text_w > side:
        text_scale *= side / text_w
        text_w = side
    cv2.putText(sheet, label, (left + (side - text_w) // 2, y0 + arrow_h + gap + int(round(22 * text_scale))),
                cv2.FONT_HERSHEY_SIMPLEX, text_scale, 0, max(1, line // 2), cv2.LINE_AA)
    return Sheet(sheet, left, top, side, per_mm * 1000.0)


def png_bytes(image: NDArray[np.uint8], pixels_per_metre: float) -> bytes:
    """A grey PNG of ``image`` with a pHYs chunk, so that it prints at ``pixels_per_metre``."""
    ok, encoded = cv2.imencode('.png', image)
    if not ok:
        raise ValueError('cannot encode the PNG')
    data = encoded.tobytes()
    ppm = int(round(pixels_per_metre))
    body = b'pHYs' + struct.pack('>IIB', ppm, ppm, 1)
    chunk = struct.pack('>I', 9) + body + struct.pack('>I', zlib.crc32(body) & 0xFFFFFFFF)
    end_of_header = 8 + 8 + 13 + 4  # signature, IHDR length+type, IHDR data, CRC
    return data[:end_of_header] + chunk + data[end_of_header:]


def png_pixels_per_metre(data: bytes) -> float | None:
    """The resolution in a PNG's pHYs chunk [px/m], or None."""
    at = 8
    while at + 8 <= len(data):
        length, kind = struct.unpack('>I4s', data[at:at + 8])
        if kind == b'pHYs':
            x, _y, unit = struct.unpack('>IIB', data[at + 8:at + 17])
            return float(x) if unit == 1 else None
        at += 12 + length
    return None


A4_MM = (210.0, 297.0)
PT_PER_MM = 72.0 / MM_PER_INCH


def pdf_bytes(sheets: list[Sheet], page_mm: tuple[float, float] = A4_MM, margin_mm: float = 10.0) -> bytes:
    """A PDF of the sheets at their own resolution (each marker square exactly its size in mm),
    placed in rows on pages of ``page_mm``."""
    placed: list[list[tuple[Sheet, float, float]]] = [[]]
    x = y = margin_mm
    row = 0.0
    for sheet in sheets:
        w, h = (n / sheet.pixels_per_metre * 1000.0 for n in (sheet.image.shape[1], sheet.image.shape[0]))
        if w > page_mm[0] - 2 * margin_mm or h > page_mm[1] - 2 * margin_mm:
            raise ValueError(f'a marker sheet of {w:.0f} x {h:.0f} mm does not fit on a {page_mm} mm page')
        if x + w > page_mm[0] - margin_mm:
            x, y, row = margin_mm, y + row, 0.0
        if y + h > page_mm[1] - margin_mm:
            placed.append([])
            x, y, row = margin_mm, margin_mm, 0.0
        placed[-1].append((sheet, x, y))
        x, row = x + w, max(row, h)
    objects: list[bytes] = []

    def add(body: bytes) -> int:
        objects.append(body)
        return len(objects)

    page_w, page_h = page_mm[0] * PT_PER_MM, page_mm[1] * PT_PER_MM
    pages_id = 2
    add(b'<< /Type /Catalog /Pages 2 0 R >>')
    add(b'')  # the page tree, filled in below
    kids = []
    for page in placed:
        content, xobjects = [], []
        for k, (sheet, x_mm, y_mm) in enumerate(page):
            h_px, w_px = sheet.image.shape
            data = zlib.compress(sheet.image.tobytes(), 9)
            image_id = add(b'<< /Type /XObject /Subtype /Image /Width %d /Height %d /ColorSpace /DeviceGray '
                           b'/BitsPerComponent 8 /Filter /FlateDecode /Length %d >>\nstream\n' % (w_px, h_px, len(data))
                           + data + b'\nendstream')
            w_pt, h_pt = (n / sheet.pixels_per_metre * 1000.0 * PT_PER_MM for n in (w_px, h_px))
            x_pt, y_pt = x_mm * PT_PER_MM, page_h - y_mm * PT_PER_MM - h_pt
            content.append(b'q %.4f 0 0 %.4f %.4f %.4f cm /Im%d Do Q' % (w_pt, h_pt, x_pt, y_pt, k))
            xobjects.append(b'/Im%d %d 0 R' % (k, image_id))
        stream = b'\n'.join(content)
        content_id = add(b'<< /Length %d >>\nstream\n' % len(stream) + stream + b'\nendstream')
        kids.append(add(b'<< /Type /Page /Parent 2 0 R /MediaBox [0 0 %.4f %.4f] /Resources << /XObject << %s >> >> '
                        b'/Contents %d 0 R >>' % (page_w, page_h, b' '.join(xobjects), content_id)))
    objects[pages_id - 1] = b'<< /Type /Pages /Kids [%s] /Count %d >>' % (
        b' '.join(b'%d 0 R' % k for k in kids), len(kids))
    out = bytearray(b'%PDF-1.4\n')
    offsets = []
    for number, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b'%d 0 obj\n' % number + body + b'\nendobj\n'
    xref = len(out)
    out += b'xref\n0 %d\n0000000000 65535 f \n' % (len(objects) + 1)
    out += b''.join(b'%010d 00000 n \n' % o for o in offsets)
    out += b'trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n' % (len(objects) + 1, xref)
    return bytes(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='iocs-markers', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--agents', type=int, required=True)
    parser.add_argument('--size-mm', type=float, default=50.0, help='printed marker side [mm], quiet zone included')
    parser.add_argument('--kind', choices=('orb', 'aruco'), default='orb')
    parser.add_argument('--dpi', type=float, default=DEFAULT_DPI, help='print resolution (default 300)')
    parser.add_argument('--output', default='markers')
    args = parser.parse_args(argv)
    if not 1 <= args.agents <= 50:
        print('iocs-markers: --agents must be 1..50', file=sys.stderr)
        return 2
    if not (math.isfinite(args.size_mm) and 5.0 <= args.size_mm <= 180.0):
        print('iocs-markers: --size-mm must be 5..180 (the sheet must fit on A4)', file=sys.stderr)
        return 2
    if not (math.isfinite(args.dpi) and 72.0 <= args.dpi <= 1200.0):
        print('iocs-markers: --dpi must be 72..1200', file=sys.stderr)
        return 2
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    sheets = [marker_sheet(args.kind, i, args.size_mm, args.dpi) for i in range(args.agents)]
    for i, sheet in enumerate(sheets):
        (out / f'agent_{i}_{args.kind}.png').write_bytes(png_bytes(sheet.image, sheet.pixels_per_metre))
    (out / f'markers_{args.kind}.pdf').write_bytes(pdf_bytes(sheets))
    dpi = sheets[0].pixels_per_metre * MM_PER_INCH / 1000.0
    print(f'wrote {args.agents} {args.kind} markers of {args.size_mm:g} mm ({sheets[0].side} px at {dpi:.1f} dpi) '
          f'to {out}/ (PNGs and markers_{args.kind}.pdf; print at 100 %, no "fit to page")')
    return 0


if __name__ == '__main__':
    sys.exit(main())
