"""``tellonav markers``: a PDF of ArUco markers to print, each at its exact size, with a scale bar.

    tellonav markers --ids 1,2,3,50 --size 0.0957 [--dictionary DICT_7X7_100] --out markers.pdf
    tellonav markers --course config/courses/thesis1.yaml --out course1.pdf

The edge: reads the course and the target table, writes the PDF. The layout is
:mod:`tellonav.tools.printing`, the drawing :mod:`tellonav.tools.pdf`.
"""

from __future__ import annotations

import argparse
import os
import secrets
from pathlib import Path

from tellonav.cliargs import add_command, in_range
from tellonav.config import Fields, read_yaml
from tellonav.course import MARKER_SIZE
from tellonav.errors import ConfigError

REPO_CONFIG = Path(__file__).resolve().parents[2] / "config"
DEFAULT_SIZE_M = 0.0957
DEFAULT_DICTIONARY = "DICT_7X7_100"


def marker_ids(text: str) -> tuple[int, ...]:
    """``"1,2,3,50"`` -> ``(1, 2, 3, 50)``; an id twice, a negative or non-whole one, or none refused
    (the dictionary's range is checked once the dictionary is known)."""
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise argparse.ArgumentTypeError(f"expected marker ids separated by commas (like 1,2,3,50), got {text!r}")
    ids: list[int] = []
    for p in parts:
        try:
            i = int(p, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"marker id {p[:20]!r} is not a whole number") from None
        if i < 0:
            raise argparse.ArgumentTypeError(f"marker id {i} is negative")
        if i in ids:
            raise argparse.ArgumentTypeError(f"marker {i} appears twice")
        ids.append(i)
    return tuple(ids)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers, "markers", run, "a PDF of markers to print at their exact size (by id, or a whole course)",
        "Write a PDF of ArUco markers on A4 pages: each at its exact size (the black square, edge to edge) with "
        "its white border, its id and type beside it, and a 10 cm scale bar on every page to check the printer's "
        "scaling. Print it at 100 % (actual size), not 'fit to page'.",
    )  # fmt: skip
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--ids", type=marker_ids, metavar="ID,ID,...", help="the markers to print, like 1,2,3,50")
    which.add_argument("--course", metavar="FILE", help="a course file: its markers, sizes, types and dictionary")
    p.add_argument(
        "--size",
        type=in_range(MARKER_SIZE),
        default=None,
        metavar="M",
        help=f"with --ids: each marker's size in metres, black edge to black edge, {MARKER_SIZE} "
        f"(default {DEFAULT_SIZE_M})",
    )
    p.add_argument(
        "--dictionary", default=None, help=f"with --ids: the ArUco dictionary (default {DEFAULT_DICTIONARY})"
    )
    p.add_argument(
        "--targets",
        default=str(REPO_CONFIG / "targets" / "thesis.yaml"),
        metavar="FILE",
        help="the target table whose id;type file gives the types (default config/targets/thesis.yaml)",
    )
    p.add_argument("--out", required=True, metavar="FILE.pdf", help="the PDF to write (replaced if it exists)")


def load_marker_types(targets: str) -> dict[int, str]:
    """The id -> type key table the target table file names (``marker_types:``, a csv beside it)."""
    f = Fields(read_yaml(targets, "target table"), targets)
    from tellonav.course import read_marker_types

    return read_marker_types(Path(targets).parent / f.str("marker_types"))


def check_writable(path: str, option: str = "--out") -> None:
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option}: {p} is a directory, not a file to write")
    if not p.parent.is_dir():
        raise ConfigError(f"{option}: {p}: the folder {p.parent} does not exist")


def write_atomically(path: str, data: bytes, option: str = "--out") -> None:
    """``data`` into ``path`` through a temporary file beside it, so a failure leaves no half a PDF (the
    file gets the umask's permissions, as any file the user writes)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as out:
            out.write(data)
        os.replace(tmp, p)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"{option}: {p}: cannot write: {e.strerror or e}") from None


def run(args: argparse.Namespace) -> int:
    from tellonav.markers import aruco_dictionary, check_dictionary, dictionary_size
    from tellonav.tools.printing import MarkerSpec, check_ids, layout, size_text

    check_writable(args.out)
    types = load_marker_types(args.targets)
    if args.course is not None:
        for option, value in (("--size", args.size), ("--dictionary", args.dictionary)):
            if value is not None:
                raise ConfigError(f"{option}: not with --course (the course file gives each marker's)")
        from tellonav.course import load_course

        course = load_course(args.course)
        dictionary, source = course.dictionary, args.course
        specs = tuple(
            MarkerSpec(m.marker_id, m.size_m, m.type if m.type is not None else types.get(m.marker_id))
            for m in course.markers
        )
    else:
        dictionary, source = args.dictionary or DEFAULT_DICTIONARY, ""
        try:
            check_dictionary(dictionary)
        except ConfigError as e:
            raise ConfigError(f"--dictionary: {e}") from None
        check_ids(args.ids, dictionary, dictionary_size(dictionary))
        size = DEFAULT_SIZE_M if args.size is None else args.size
        specs = tuple(MarkerSpec(i, size, types.get(i)) for i in args.ids)

    from tellonav.tools.pdf import render_pdf, text_width

    cells = int(aruco_dictionary(dictionary).markerSize) + 2
    sheet = layout(specs, dictionary, cells, text_width(), source=source)
    write_atomically(args.out, render_pdf(sheet, f"tellonav markers: {dictionary}"))
    placed = sum(len(page.placements) for page in sheet.pages)
    pages = len(sheet.pages)
    sizes = ", ".join(sorted({size_text(s.size_m) for s in specs}))
    print(
        f"tellonav markers: {placed} {dictionary} marker{'s' * (placed != 1)} ({sizes}) on {pages} {sheet.page.name} "
        f"page{'s' * (pages != 1)}: {args.out}; print at 100 % (actual size), then check the 10 cm bar"
    )
    return 0
