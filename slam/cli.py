"""``tellonav map build`` and ``tellonav map export`` (the edge: files, terminal, progress bar).

``register(subparsers)`` adds the ``map`` command; further SLAM commands (the live ``slam`` service)
can be added next to it in :func:`register`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

from tqdm import tqdm

from slam.build import METHODS, BuildConfig, BuildResult, build_map, tum_text
from slam.cliargs import add_estimator_arguments, add_marker_arguments, check_marker_ids, estimator_settings
from slam.export import FORMATS, aruco_builtin_name, aruco_dictionary_text, export_map
from slam.inputs import detect_ahead, image_files, input_kind, open_input
from slam.mapfile import load_map, save_map, write_text_atomic
from tellonav.camera import load_camera
from tellonav.cliargs import add_camera_argument, add_command, finite_float
from tellonav.errors import ConfigError, InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("map", help="build a marker map offline, or export one to other tools")
    sub = p.add_subparsers(dest="map_command", metavar="SUBCOMMAND")
    sub.required = True
    build = add_command(
        sub, "build", run_build,
        "build a marker map and camera trajectory from a flight log, video, images or a detections CSV",
        "INPUT: a flight log (.mcap), a video (mp4, avi, mkv, mov, raw .h264), a folder of images or one image, "
        "or a CSV of corner detections 'stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3' (stamps in s).",
    )  # fmt: skip
    _add_build_arguments(build)
    export = add_command(sub, "export", run_export, "convert a tellonav map to ArUco, TagSLAM, fiducial_slam or JSON")
    export.add_argument("map", metavar="MAP")
    export.add_argument("--format", required=True, choices=FORMATS, dest="fmt")
    export.add_argument("--out", metavar="FILE", help="output file (default: standard output)")


def _add_build_arguments(b: argparse.ArgumentParser) -> None:
    b.add_argument("input", metavar="INPUT")
    add_camera_argument(b, "ROS camera_info or OpenCV YAML", required=True)
    add_marker_arguments(b)
    b.add_argument("--fps", type=finite_float(0.01, 1000, "frames/s"), default=30.0,
                   help="stamps of images/videos: index / fps, [0.01, 1000] frames/s (default 30)")
    add_estimator_arguments(b, METHODS, "batch", "the logged")
    b.add_argument("--map", required=True, metavar="OUT.yaml", help="where to write the map")
    b.add_argument("--trajectory", metavar="OUT.tum", help="where to write world_T_cam per frame (TUM)")
    b.add_argument("--quiet", action="store_true", help="no progress bar and no summary")


# --- progress ---------------------------------------------------------------------------------------


@contextmanager
def progress_bar(total: int | None, stream: TextIO, *, quiet: bool) -> Iterator[Callable[[int], None] | None]:
    """tqdm's bar on ``stream`` (stderr) while a build runs; yields ``progress(done)``, ``done`` the frames
    so far, or None (no bar) when ``quiet`` or ``stream`` is not a terminal, so a pipe or log gets nothing."""
    if quiet or not stream.isatty():
        yield None
        return
    size = _unsized_terminal(stream)
    with tqdm(total=total, file=stream, desc="map build", unit=" frames", mininterval=0.1, **size) as bar:
        yield lambda done: bar.update(done - bar.n)  # build_map counts up; tqdm takes steps


def _unsized_terminal(stream: TextIO) -> dict[str, int]:
    """tqdm's size options: none (tqdm measures the terminal) unless the terminal reports 0 x 0, as a
    bare pseudo-terminal does; tqdm would then hide its bar (0 rows) and draw an empty line, so 80 x 24."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (OSError, ValueError):  # no file descriptor (io.UnsupportedOperation is both)
        return {}
    return {} if size.columns > 0 and size.lines > 0 else {"ncols": 80, "nrows": 24}


def _estimated_frames(path: Path) -> int | None:
    """Frame count when cheap to know (images, CSV stamps, video metadata), else None."""
    try:
        kind = input_kind(path)
        if kind == "images":
            return len(image_files(path))
        if kind == "image":
            return 1
        if kind == "csv":
            stamps = set()
            with open(path, encoding="utf-8") as f:
                for line in f:
                    head = line.split(",", 1)[0].strip()
                    if head and head[0].isdigit():
                        stamps.add(head)
            return len(stamps)
        if kind == "video":
            import av

            with av.open(str(path), format="h264" if path.suffix.lower() in (".h264", ".264") else None) as c:
                n = int(c.streams.video[0].frames) if c.streams.video else 0
            return n or None
    except Exception:  # only an estimate: real errors surface when the input is read
        return None
    return None


# --- commands -----------------------------------------------------------------------------------------


def check_writable(path: str, option: str) -> None:
    """Fail at once (not after a long build) when ``path`` cannot be an output file."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option}: {p} is a directory, not a file to write")
    if not p.parent.is_dir():
        raise ConfigError(f"{option}: {p}: the folder {p.parent} does not exist")


def run_build(args: argparse.Namespace) -> int:
    check_marker_ids(args.dictionary, args.origin, args.marker_sizes)
    check_writable(args.map, "--map")
    if args.trajectory:
        check_writable(args.trajectory, "--trajectory")
    config = BuildConfig(
        marker_size_m=args.marker_size,
        marker_sizes_m=args.marker_sizes,
        border_margin=args.border_margin,
        fps=args.fps,
        method=args.method,
        **estimator_settings(args),
    )
    camera = load_camera(args.camera)
    path = Path(args.input)
    frames = detect_ahead(
        open_input(path, fps=config.fps, camera=camera, detector_config=config.detector_config()),
        camera,
        config.detector_config(),
    )
    quiet = args.quiet or not sys.stderr.isatty()
    total = None if quiet else _estimated_frames(path)
    t0 = time.monotonic()
    with progress_bar(total, sys.stderr, quiet=quiet) as progress:
        result = build_map(frames, camera, config, progress=progress)
    elapsed = time.monotonic() - t0
    save_map(result.map, args.map)
    if args.trajectory:
        _write_text(Path(args.trajectory), tum_text(result.trajectory))
    if not args.quiet:
        _print_summary(result, elapsed, args)
    return 0


def _print_summary(result: BuildResult, elapsed_s: float, args: argparse.Namespace) -> None:
    out = sys.stdout
    for line in result.summary.lines():
        print(line, file=out)
    print(f"time: {elapsed_s:.2f} s", file=out)
    print(f"map written to {args.map}", file=out)
    if args.trajectory:
        print(f"trajectory ({len(result.trajectory)} poses, world_T_cam, TUM) written to {args.trajectory}", file=out)


def _write_text(path: Path, text: str) -> None:
    try:
        write_text_atomic(path, text)
    except OSError as e:
        raise InputError(f"{path}: cannot write: {e.strerror or e}") from e


def run_export(args: argparse.Namespace) -> int:
    if args.out and args.out != "-":
        check_writable(args.out, "--out")
    m = load_map(args.map)
    dictionary_file = None
    if args.fmt == "aruco" and aruco_builtin_name(m.dictionary) is None:
        # the ArUco library lacks it: OpenCV's dictionary beside the map (the working directory for
        # stdout), named absolute because aruco opens the name relative to the working directory
        folder = Path(args.out).parent if args.out and args.out != "-" else Path.cwd()
        dictionary_file = (folder / f"{m.dictionary}.dict").resolve()
        _write_text(dictionary_file, aruco_dictionary_text(m.dictionary))
        print(f"the ArUco library has no {m.dictionary}: wrote its dictionary file {dictionary_file}, "
              "named in the map's aruco_bc_dict", file=sys.stderr)
    text = export_map(m, args.fmt, aruco_dictionary_file=None if dictionary_file is None else str(dictionary_file))
    if args.out and args.out != "-":
        _write_text(Path(args.out), text)
    else:
        sys.stdout.write(text)
    return 0
