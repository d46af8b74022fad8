"""``tellonav markers``: the PDF, rasterised at 300 dpi, decodes to exactly the asked markers at their sizes.

Every sheet is judged from its pixels: pypdfium2 renders each page at 300 dpi, ``cv2.aruco.ArucoDetector``
with the asked dictionary finds the markers, each side is measured from the detected corners
(px / 300 * 25.4 mm), and the scale bar from its dark pixels; the labels from the page's text.
"""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pypdfium2 as pdfium
import pytest
from conftest import REPO

from tellonav import cli
from tellonav.course import parse_marker_types
from tellonav.errors import ConfigError
from tellonav.markers import marker_image
from tellonav.tools.markers_cli import marker_ids
from tellonav.tools.pdf import text_width
from tellonav.tools.printing import (
    MarkerSpec,
    PageSpec,
    black_runs,
    largest_marker_m,
    layout,
    marker_bits,
)

DPI = 300
MM_PER_PX = 25.4 / DPI
TOLERANCE_MM = 0.5
A4_PX = (round(210 / MM_PER_PX), round(297 / MM_PER_PX))  # (2480, 3508)
THESIS_TYPES = {
    1: "Origin",
    2: "Right sideways",
    3: "Right sideways",
    4: "Right sideways",
    39: "Rotate right corner 1",
    40: "Rotate right corner 3",
    13: "Left sideways",
    32: "Rotate left corner 3",
    50: "End",
}


# --- reading a sheet back from its pixels ---------------------------------------------------------------


def _pages(pdf: Path) -> list[tuple[np.ndarray, str]]:
    """Each page as a 300 dpi grey image and its text."""
    doc = pdfium.PdfDocument(str(pdf))
    out = []
    for page in doc:
        img = np.asarray(page.render(scale=DPI / 72, grayscale=True).to_pil().convert("L"))
        out.append((img, page.get_textpage().get_text_range()))
    return out


def _detect(img: np.ndarray, dictionary: str) -> dict[int, np.ndarray]:
    """Marker id -> its four side lengths in mm, from the detected corners."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    corners, ids, _ = detector.detectMarkers(img)
    found: dict[int, np.ndarray] = {}
    for c, i in zip(corners, [] if ids is None else ids.ravel(), strict=True):
        c = c.reshape(4, 2).astype(float)
        assert int(i) not in found, f"marker {i} twice on one page"
        found[int(i)] = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1) * MM_PER_PX
    return found


def _scale_bar_mm(img: np.ndarray) -> float:
    """The length of the page's one scale bar: the dark component 9-11 cm wide and under 1 cm tall, measured
    along its body's rows by darkness (so the anti-aliased end pixels count by their coverage)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats((img < 128).astype(np.uint8), connectivity=8)
    bars = [
        i
        for i in range(1, n)
        if 90 < stats[i, cv2.CC_STAT_WIDTH] * MM_PER_PX < 110 and stats[i, cv2.CC_STAT_HEIGHT] * MM_PER_PX < 10
    ]
    assert len(bars) == 1, f"expected one scale bar, found {len(bars)}"
    x, y, w, h = (int(v) for v in stats[bars[0], :4])
    mine = labels[y : y + h, x : x + w] == bars[0]
    body = [r for r in range(h) if mine[r].sum() >= 0.98 * w]  # rows across the whole bar (not the ticks)
    assert len(body) >= 10, "the bar's body is not there"
    body = body[2:-2]  # not its anti-aliased top and bottom rows
    coverage = (255.0 - img[y + np.array(body), max(x - 4, 0) : x + w + 4]) / 255.0
    return float(coverage.sum(axis=1).mean()) * MM_PER_PX


def check_sheet(pdf: Path, dictionary: str, sizes_m: dict[int, float], types: dict[int, str]) -> int:
    """The PDF holds exactly ``sizes_m``'s markers, each once, at its size within 0.5 mm, with its id and
    type printed on its page; every page is A4 with a 10 cm scale bar and the 100 % instruction. Returns
    the number of pages."""
    pages = _pages(pdf)
    seen: dict[int, int] = {}
    for n, (img, text) in enumerate(pages, start=1):
        assert abs(img.shape[1] - A4_PX[0]) <= 1 and abs(img.shape[0] - A4_PX[1]) <= 1, img.shape
        assert abs(_scale_bar_mm(img) - 100.0) <= TOLERANCE_MM, f"page {n}: bar {_scale_bar_mm(img):.2f} mm"
        assert "100 %" in text and "actual size" in text and "fit to page" in text
        assert f"page {n} of {len(pages)}" in text
        found = _detect(img, dictionary)
        assert found, f"page {n} has no marker"
        for marker_id, sides in found.items():
            assert marker_id not in seen, f"marker {marker_id} on pages {seen[marker_id]} and {n}"
            seen[marker_id] = n
            assert marker_id in sizes_m, f"page {n}: marker {marker_id} was not asked for"
            error = np.abs(sides - sizes_m[marker_id] * 1000.0)
            assert error.max() <= TOLERANCE_MM, f"marker {marker_id}: sides {sides} mm, asked {sizes_m[marker_id]} m"
            label = text[text.index(f"id {marker_id}\r\n") :]
            assert label.split("\r\n")[1] == types[marker_id], label[:80]
    assert set(seen) == set(sizes_m)
    return len(pages)


def _main(*args: str) -> int:
    return cli.main(["markers", *args])


# --- whole sheets ---------------------------------------------------------------------------------------


@pytest.mark.process
def test_ids_as_a_process_print_at_their_size_with_their_types(tmp_path: Path) -> None:
    out = tmp_path / "m.pdf"
    done = subprocess.run(
        [sys.executable, "-m", "tellonav.cli", "markers", "--ids", "1,2,3,50", "--size", "0.0957", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "4 DICT_7X7_100 markers (95.7 mm) on 2 A4 pages" in done.stdout
    sizes = dict.fromkeys((1, 2, 3, 50), 0.0957)
    assert check_sheet(out, "DICT_7X7_100", sizes, THESIS_TYPES) == 2  # two 9.57 cm markers to a page
    data = out.read_bytes()
    assert b"/PrintScaling /None" in data  # viewers' print dialogs start at 100 %, not "fit"


def test_a_course_prints_its_markers_sizes_and_types(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "course1.pdf"
    assert _main("--course", str(REPO / "config/courses/thesis1.yaml"), "--out", str(out)) == 0
    assert "9 DICT_7X7_100 markers" in capsys.readouterr().out
    assert check_sheet(out, "DICT_7X7_100", dict.fromkeys(THESIS_TYPES, 0.0957), THESIS_TYPES) == 5


def test_a_course_s_own_sizes_types_and_dictionary_win(tmp_path: Path) -> None:
    course = tmp_path / "mine.yaml"
    course.write_text(
        textwrap.dedent(
            """\
            format: tellonav-course/1
            dictionary: DICT_6X6_250
            marker_size_m: 0.05
            origin_id: 1
            room: {min_m: [-1, -1, 0], max_m: [2, 2, 2]}
            start: {position_m: [0, -0.5, 0]}
            markers:
              - {id: 1, position_m: [0, 0, 0]}
              - {id: 7, type: Left sideways, size_m: 0.08, position_m: [0.5, 0, 0]}
              - {id: 200, size_m: 0.03, position_m: [1, 0, 0]}
              - {id: 50, type: end, position_m: [1.5, 0, 0]}
            """
        )
    )
    out = tmp_path / "mine.pdf"
    assert _main("--course", str(course), "--out", str(out)) == 0
    sizes = {1: 0.05, 7: 0.08, 200: 0.03, 50: 0.05}
    types = {1: "Origin", 7: "Left sideways", 200: "no type (not in the target table)", 50: "End"}
    assert check_sheet(out, "DICT_6X6_250", sizes, types) == 1  # all four fit one page
    assert not _detect(_pages(out)[0][0], "DICT_7X7_100")  # and they are 6x6 markers, not the default's


def test_a_large_marker_fits_alone_with_its_label_below(tmp_path: Path) -> None:
    out = tmp_path / "big.pdf"
    assert _main("--ids", "5", "--size", "0.16", "--out", str(out)) == 0
    assert check_sheet(out, "DICT_7X7_100", {5: 0.16}, {5: "Right sideways"}) == 1


def test_another_dictionary_several_to_a_page(tmp_path: Path) -> None:
    out = tmp_path / "d4.pdf"
    assert _main("--ids", "0,7,49,12,3", "--size", "0.05", "--dictionary", "DICT_4X4_50", "--out", str(out)) == 0
    types = {0: "no type (not in the target table)", 7: "Right sideways", 49: "Rotate right corner 3"}
    types |= {12: "Left sideways", 3: "Right sideways"}
    pages = check_sheet(out, "DICT_4X4_50", dict.fromkeys(types, 0.05), types)
    assert pages == 2
    assert len(_detect(_pages(out)[0][0], "DICT_4X4_50")) == 3  # three 5 cm markers on the first page


# --- bad input: one line, non-zero exit, no traceback, no file -------------------------------------------

BAD = {
    "id outside the dictionary": (["--ids", "1,100"], "--ids: marker 100 is not in DICT_7X7_100 (0..99)"),
    "id outside another dictionary": (["--ids", "50", "--dictionary", "DICT_4X4_50"], "not in DICT_4X4_50 (0..49)"),
    "duplicate id": (["--ids", "1,2,1"], "--ids: marker 1 appears twice"),
    "negative id": (["--ids", "-3"], "--ids"),
    "id not a number": (["--ids", "one"], "--ids: marker id 'one' is not a whole number"),
    "empty ids": (["--ids", ""], "--ids: expected marker ids"),
    "size 0": (["--ids", "1", "--size", "0"], "--size: must be a finite number in [0.01, 2] m, got 0"),
    "negative size": (["--ids", "1", "--size", "-0.1"], "--size: must be a finite number"),
    "nan size": (["--ids", "1", "--size", "nan"], "--size: must be a finite number in [0.01, 2] m, got nan"),
    "larger than a page": (["--ids", "1", "--size", "0.17"], "the largest DICT_7X7_100 marker that fits is 163.64 mm"),
    "far larger than a page": (["--ids", "1", "--size", "1.5"], "does not fit on an A4 page's printable area"),
    "unknown dictionary": (["--ids", "1", "--dictionary", "DICT_9X9"], "--dictionary: unknown dictionary"),
    "missing course": (["--course", "no/such/course.yaml"], "no/such/course.yaml: cannot read the course file"),
    "course and ids": (["--course", "config/courses/thesis1.yaml", "--ids", "1"], "not allowed with"),
    "course and size": (["--course", "config/courses/thesis1.yaml", "--size", "0.1"], "--size: not with --course"),
    "neither": ([], "one of the arguments --ids --course is required"),
    "missing targets": (["--ids", "1", "--targets", "no/targets.yaml"], "no/targets.yaml: cannot read"),
}


@pytest.mark.process
def test_bad_input_is_one_line_and_a_non_zero_exit(tmp_path: Path) -> None:
    out = tmp_path / "never.pdf"
    for name, (args, expected) in BAD.items():
        done = subprocess.run(
            [sys.executable, "-m", "tellonav.cli", "markers", *args, "--out", str(out)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode != 0, name
        lines = done.stderr.splitlines()
        assert len(lines) == 1 and "Traceback" not in done.stderr, (name, done.stderr)
        assert expected in lines[0] and "error" in lines[0], (name, lines[0])
        assert not out.exists() and list(tmp_path.iterdir()) == [], name


def test_an_unusable_out_is_refused_before_anything(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _main("--ids", "1", "--out", str(tmp_path / "no" / "m.pdf")) == 1
    assert f"--out: {tmp_path / 'no' / 'm.pdf'}: the folder" in capsys.readouterr().err
    assert _main("--ids", "1", "--out", str(tmp_path)) == 1
    assert "is a directory" in capsys.readouterr().err


# --- the pure core --------------------------------------------------------------------------------------


def _overlap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> bool:
    """Two rectangles (x, y, w, h) share more than an edge."""
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


@pytest.mark.parametrize("count, size_m, per_page", [(4, 0.0957, 2), (40, 0.02, 24), (7, 0.16, 1), (12, 0.045, 8)])
def test_layout_keeps_every_marker_and_label_on_the_paper_and_apart(count: int, size_m: float, per_page: int) -> None:
    page = PageSpec()
    width = text_width()
    specs = tuple(MarkerSpec(i, size_m, "rotate_right_corner_1") for i in range(count))
    sheet = layout(specs, "DICT_7X7_100", 9, width)
    assert [p.spec for pg in sheet.pages for p in pg.placements] == list(specs)  # all of them, in the order given
    for pg in sheet.pages:
        bar_bottom = pg.scale_bar.y_m + pg.scale_bar.thickness_m
        footer_top = pg.footer[2]
        boxes = []
        for p in pg.placements:
            x, y, side = p.outline_m
            assert side == pytest.approx(size_m * 11 / 9)  # one cell of white on every side
            assert (p.x_m - x, p.y_m - y) == (pytest.approx(size_m / 9), pytest.approx(size_m / 9))
            label = (
                p.label_x_m,
                p.label_y_m,
                max(width(t.text, t.size_pt, t.bold) for t in p.label),
                sum(t.height_m for t in p.label),
            )
            for bx, by, bw, bh in ((x, y, side, side), label):
                assert bx >= page.margin_m - 1e-12 and by >= bar_bottom + page.gap_m - 1e-12
                assert bx + bw <= page.width_m - page.margin_m + 1e-12
                assert by + bh <= footer_top - page.gap_m + 1e-12
            boxes += [(x, y, side, side), label]
        for a, b in itertools.combinations(boxes, 2):
            assert not _overlap(a, b), (a, b)
    assert max(len(pg.placements) for pg in sheet.pages) == per_page
    assert len(sheet.pages) == -(-count // per_page)


def test_the_largest_marker_fits_and_a_tenth_of_a_millimetre_more_does_not() -> None:
    largest = largest_marker_m(PageSpec(), 9, 1.0)
    assert largest == pytest.approx(0.200 * 9 / 11)
    sheet = layout((MarkerSpec(1, largest, None),), "DICT_7X7_100", 9, text_width())
    assert len(sheet.pages) == 1 and sheet.pages[0].placements[0].label_y_m > sheet.pages[0].placements[0].y_m
    with pytest.raises(ConfigError, match=r"^--size: marker 3 at 163.74 mm .* fits is 163.64 mm$"):
        layout((MarkerSpec(1, 0.05, None), MarkerSpec(3, largest + 1e-4, None)), "DICT_7X7_100", 9, text_width())
    with pytest.raises(ConfigError, match=r"^c\.yaml: marker 3 "):
        layout((MarkerSpec(3, 0.5, None),), "DICT_7X7_100", 9, text_width(), source="c.yaml")


@pytest.mark.parametrize("dictionary, marker_id", [("DICT_7X7_100", 1), ("DICT_4X4_50", 49), ("DICT_5X5_250", 0)])
def test_the_drawn_runs_are_the_marker_s_cells(dictionary: str, marker_id: int) -> None:
    bits = marker_bits(dictionary, marker_id)
    cells = bits.shape[0]
    assert bits[0].all() and bits[-1].all() and bits[:, 0].all() and bits[:, -1].all()  # the black border
    drawn = np.zeros_like(bits)
    for row, col, length in black_runs(bits):
        assert not drawn[row, col : col + length].any()
        drawn[row, col : col + length] = True
    assert (drawn == bits).all()
    big = marker_image(dictionary, marker_id, cells * 10, quiet_zone_cells=0)
    assert (big[5::10, 5::10] < 128).tolist() == bits.tolist()


def test_the_thesis_table_and_bad_tables(tmp_path: Path) -> None:
    csv = REPO / "config/targets/thesis_marker_conf.csv"
    types = parse_marker_types(csv.read_text(), str(csv))
    assert len(types) == 50 and types[1] == "origin" and types[40] == "rotate_right_corner_3" and types[50] == "end"
    for text, message in [
        ("1;Origin\n2;Sideways\n", r"^t\.csv:2: unknown type 'Sideways'"),
        ("1;Origin\n1;End\n", r"^t\.csv:2: marker id 1 appears twice"),
        ("# c\n1;Origin;x\n", r"^t\.csv:2: expected 'id;type'"),
        ("x;Origin\n", r"^t\.csv:1: marker id 'x' is not a whole number"),
        ("-1;Origin\n", r"^t\.csv:1: marker id -1 is negative"),
        ("\n# nothing\n", r"^t\.csv: no 'id;type' lines"),
    ]:
        with pytest.raises(ConfigError, match=message):
            parse_marker_types(text, "t.csv")


def test_ids_option() -> None:
    assert marker_ids("1, 2,3,50") == (1, 2, 3, 50)
    for bad in ("", "1,", "1,1", "-1", "1.5", "0x10"):
        with pytest.raises(argparse.ArgumentTypeError):
            marker_ids(bad)
