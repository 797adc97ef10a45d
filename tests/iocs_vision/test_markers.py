"""Printable markers: the asked physical size (PNG pHYs, PDF), nothing printed near the marker,
templates that are exact samples of the printed pattern."""

import re
import subprocess
import sys
import zlib

import cv2
import numpy as np
import pytest

from iocs_vision.markers import (
    PT_PER_MM,
    aruco_cells,
    aruco_template,
    marker_image,
    marker_sheet,
    orb_cells,
    orb_template,
    png_bytes,
    png_pixels_per_metre,
)


@pytest.mark.parametrize('kind', ['orb', 'aruco'])
def test_markers_command_writes_pngs_and_a_pdf_at_the_asked_size(tmp_path, kind):
    proc = subprocess.run([sys.executable, '-m', 'iocs_vision.markers', '--agents', '3', '--size-mm', '70',
                           '--kind', kind, '--output', str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [f'agent_{i}_{kind}.png' for i in range(3)] + [
        f'markers_{kind}.pdf']
    layout = marker_sheet(kind, 0, 70.0)
    for agent in range(3):
        data = (tmp_path / f'agent_{agent}_{kind}.png').read_bytes()
        ppm = png_pixels_per_metre(data)
        assert ppm is not None
        assert layout.side / ppm * 1000.0 == pytest.approx(70.0, abs=0.01)  # the square prints at 70 mm
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
        square = image[layout.top:layout.top + layout.side, layout.left:layout.left + layout.side]
        assert np.array_equal(square, marker_image(kind, agent, layout.side))
    # The PDF places each sheet at its own resolution: the marker square is 70 mm on paper.
    pdf = (tmp_path / f'markers_{kind}.pdf').read_bytes()
    assert pdf.startswith(b'%PDF-') and pdf.rstrip().endswith(b'%%EOF')
    widths = [float(w) for w in re.findall(rb'q ([\d.]+) 0 0 [\d.]+ [\d.]+ [\d.]+ cm', pdf)]
    assert len(widths) == 3
    sheet_mm = layout.image.shape[1] / layout.pixels_per_metre * 1000.0
    assert widths == pytest.approx([sheet_mm * PT_PER_MM] * 3, abs=1e-3)
    assert layout.side / layout.image.shape[1] * sheet_mm == pytest.approx(70.0, abs=0.01)
    # Cross-reference table: every object offset points at its object.
    xref = int(re.search(rb'startxref\n(\d+)', pdf).group(1))
    offsets = [int(o) for o in re.findall(rb'(\d{10}) 00000 n', pdf[xref:])]
    for number, offset in enumerate(offsets, start=1):
        assert pdf[offset:].startswith(b'%d 0 obj' % number)
    images = re.findall(rb'/Width (\d+) /Height (\d+) .*?/Length (\d+) >>\nstream\n', pdf)
    assert [(int(w), int(h)) for w, h, _ in images] == [layout.image.shape[::-1]] * 3
    first = pdf.index(b'stream\n', pdf.index(b'/Subtype /Image')) + len(b'stream\n')
    raw = zlib.decompress(pdf[first:first + int(images[0][2])])
    assert np.array_equal(np.frombuffer(raw, np.uint8).reshape(layout.image.shape), layout.image)


@pytest.mark.parametrize(('kind', 'size_mm'), [('orb', 50.0), ('orb', 70.0), ('aruco', 40.0), ('aruco', 30.0)])
def test_nothing_is_printed_near_the_marker_and_the_square_is_two_tone(kind, size_mm):
    sheet = marker_sheet(kind, 2, size_mm)
    gap = int(3.0 * sheet.side / size_mm)  # 3 mm
    t, left, s = sheet.top, sheet.left, sheet.side
    band = sheet.image[t - gap:t + s + gap, left - gap:left + s + gap].copy()
    band[gap:gap + s, gap:gap + s] = 255
    assert band.min() == 255  # arrow, label and cut marks keep 3 mm away (the ArUco quiet zone stays white)
    assert set(np.unique(sheet.marker)) <= {0, 255}  # cell edges on whole pixels
    assert sheet.image[:, :3].min() == 255 and sheet.image[:3, :].min() == 255  # nothing cut at the edge
    assert sheet.image[-3:, :].min() == 255 and sheet.image[:, -3:].min() == 255
    assert (sheet.image[:t - gap] < 128).any()  # the cut marks are there


@pytest.mark.parametrize('size', [20, 30, 40, 57])
def test_templates_are_area_samples_of_the_printed_pattern(size):
    # The detector's template of any size is the print seen by an ideal camera: box averages.
    for agent in (0, 5):
        fine = orb_template(agent, size * 30)
        assert np.abs(cv2.resize(fine, (size, size), interpolation=cv2.INTER_AREA).astype(int)
                      - orb_template(agent, size)).max() <= 1
        fine = aruco_template(agent, size * 14)
        assert np.abs(cv2.resize(fine, (size, size), interpolation=cv2.INTER_AREA).astype(int)
                      - aruco_template(agent, size)).max() <= 1


@pytest.mark.parametrize('size', [29, 30, 31, 40])
def test_aruco_tag_is_centred_exactly(size):
    # The tag's outer border is black on all four sides: the darkness profile across the marker is
    # symmetric over the quiet zone and the border cell (an off-centre tag, as with (size - inner) // 2
    # for an odd difference, is half a pixel off).
    darkness = 255.0 - aruco_template(3, size).astype(float)
    columns, rows = darkness.mean(axis=0), darkness.mean(axis=1)
    edge = int(size * 2 / 14)
    assert columns[:edge] == pytest.approx(columns[::-1][:edge], abs=0.5)
    assert rows[:edge] == pytest.approx(rows[::-1][:edge], abs=0.5)
    assert np.array_equal((aruco_cells(3) * 255).astype(np.uint8),
                          cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                                        3, 6))


def test_orb_patterns_are_distinct_at_every_quarter_turn():
    patterns = [orb_cells(a) for a in range(50)]
    for a, cells in enumerate(patterns):
        for turn in (1, 2, 3):
            assert not np.array_equal(np.rot90(cells, turn), cells)  # the heading cue
        for b in range(a):
            for turn in range(4):
                assert not np.array_equal(np.rot90(cells, turn), patterns[b])


def test_png_resolution_round_trip_and_bad_arguments(tmp_path):
    image = orb_template(0, 60)
    data = png_bytes(image, 11811.0)
    assert png_pixels_per_metre(data) == 11811.0
    assert np.array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE), image)
    ok, plain = cv2.imencode('.png', image)
    assert png_pixels_per_metre(plain.tobytes()) is None
    for args in (['--agents', '0'], ['--agents', '2', '--size-mm', '500'], ['--agents', '2', '--dpi', '10']):
        proc = subprocess.run([sys.executable, '-m', 'iocs_vision.markers', *args, '--output', str(tmp_path / 'x')],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and 'iocs-markers:' in proc.stderr
    with pytest.raises(ValueError, match='at least 12'):
        orb_template(0, 8)
