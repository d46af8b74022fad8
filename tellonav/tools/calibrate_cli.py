"""``tellonav calibrate INPUT``: the camera's intrinsics from views of a chessboard or a ChArUco board.

    tellonav calibrate DIR|VIDEO|LOG --chessboard 9x6 --square 0.025 --out CAMERA.yaml
    tellonav calibrate DIR|VIDEO|LOG --charuco 5x7 --square 0.04 --marker 0.02 --dictionary DICT_6X6_250 \\
        --out CAMERA.yaml [--keep-mount config/cameras/tello.yaml]

The edge of :mod:`tellonav.tools.calibration` (finding the board, the solve), :mod:`~.calibration_views`
(which views) and :mod:`~.calibration_yaml` (the camera file): reads the pictures (a folder of images, a
video through PyAV, a flight log's ``/tello/video`` through the driver's ``H264Decoder``), prints what it
used and rejected, and writes the camera file, then reads it back with ``load_camera``.
"""

from __future__ import annotations

import argparse
import datetime
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.inputs import IMAGE_SUFFIXES, LOG_SUFFIXES, VIDEO_SUFFIXES, image_files, read_image
from tellonav.camera import ANGLE_DEG, DISTORTION, FOCAL_PX, MOUNT_OFFSET_M, TILT_DEG
from tellonav.cliargs import add_command, in_range, int_range
from tellonav.config import Fields, read_yaml
from tellonav.errors import ConfigError, InputError
from tellonav.tools.calibration import (
    DEFAULT_SUBPIX_WINDOW_PX,
    GRID,
    LENGTH_M,
    SUBPIX_WINDOW_PX,
    Board,
    BoardDetector,
    Calibration,
    CalibrationOptions,
    Detection,
    parse_grid,
)
from tellonav.tools.calibration_views import BLUR_RATIO, MAX_VIEWS, MIN_DIFFERENCE, Selection, SelectionOptions
from tellonav.tools.calibration_yaml import Mount

log = logging.getLogger(__name__)

DEFAULT_DICTIONARY = "DICT_6X6_250"
MIN_VIEWS = int_range(1, 10_000, "views")
EVERY = int_range(1, 100_000, "frames")
HIGH_VIEW_ERROR = 3.0  # a view's RMS this many times the median is pointed out
MISSING_SHOWN = 10  # pictures without the board named in the report


def grid_type(text: str) -> tuple[int, int]:
    """argparse type for ``--chessboard`` / ``--charuco``: ``COLSxROWS``."""
    try:
        return parse_grid(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "calibrate",
        run,
        help="calibrate a camera from views of a chessboard or ChArUco board (images, a video or a flight log)",
        description="Find the camera's intrinsics (pinhole, plumb-bob distortion) from views of a calibration "
        "board and write them as a camera file for every command's --camera (the layout of config/cameras/). "
        "INPUT is a folder of images, a video (mp4, avi, mkv, mov, raw h264) or a flight log (.mcap, its "
        "/tello/video). Blurred views and near-duplicates are rejected, and beyond --max-views the most varied "
        "views are kept; the RMS reprojection error and each view's are reported.",
    )
    p.add_argument("input", metavar="INPUT", help="a folder of images, a video file or a flight log")
    kind = p.add_mutually_exclusive_group(required=True)
    kind.add_argument(
        "--chessboard", type=grid_type, metavar="COLSxROWS", help=f"a chessboard of COLSxROWS inner corners ({GRID})"
    )
    kind.add_argument(
        "--charuco", type=grid_type, metavar="COLSxROWS", help=f"a ChArUco board of COLSxROWS squares ({GRID})"
    )
    p.add_argument(
        "--square", type=in_range(LENGTH_M), required=True, metavar="M", help=f"a square's side in metres, {LENGTH_M}"
    )
    p.add_argument(
        "--marker", type=in_range(LENGTH_M), metavar="M", help="ChArUco: a marker's side in metres (under --square)"
    )
    p.add_argument("--dictionary", help=f"ChArUco: the markers' ArUco dictionary (default {DEFAULT_DICTIONARY})")
    p.add_argument(
        "--legacy-pattern",
        action="store_true",
        help="ChArUco: the pattern OpenCV before 4.6 drew (differs only for an even number of rows)",
    )
    p.add_argument("--out", required=True, metavar="CAMERA.yaml", help="the camera file to write (replaced)")
    p.add_argument("--name", help="the camera_name to write (default: the --out file's name)")
    p.add_argument(
        "--fix-aspect", action="store_true", help="fix fx/fy at 1 (OpenCV's CALIB_FIX_ASPECT_RATIO): square pixels"
    )
    # the numbers that choose views and refine corners: flag, type, default, metavar, what it means
    for flag, kind, default, metavar, text in (
        ("--min-views", MIN_VIEWS, 4, "N", f"refuse to calibrate from fewer views left after rejection, "
         f"{MIN_VIEWS.range}"),
        ("--max-views", in_range(MAX_VIEWS), 40, "N", f"calibrate from at most N views, the most varied, {MAX_VIEWS}"),
        ("--every", EVERY, 1, "N", "look at every Nth picture only (a video's or log's frames, or the folder's "
         "images); 1: every picture, the view selection chooses"),
        ("--blur-ratio", in_range(BLUR_RATIO), 1.5, "R", "reject a view whose board edges are over R times as wide "
         f"as the sharper views' (their 25th percentile), {BLUR_RATIO}"),
        ("--min-difference", in_range(MIN_DIFFERENCE), 0.01, "F", "reject a view whose board outline lies within "
         f"F of the image diagonal (on average) of a view kept, {MIN_DIFFERENCE}"),
        ("--subpix-window", in_range(SUBPIX_WINDOW_PX), DEFAULT_SUBPIX_WINDOW_PX, "PX", "chessboard: the largest "
         f"corner-refinement half-window (also never over half the corners' spacing), {SUBPIX_WINDOW_PX}; the "
         "default is OpenCV's calibration sample's"),
    ):  # fmt: skip
        p.add_argument(flag, type=kind, default=default, metavar=metavar, help=f"{text}; default {default}")
    p.add_argument(
        "--keep-mount",
        metavar="FROM.yaml",
        help="copy the body_T_cam section (the camera's mount on the drone) from this camera file",
    )
    p.add_argument(
        "--body-tilt-deg",
        type=in_range(TILT_DEG),
        metavar="DEG",
        help="write body_T_cam with the camera pitched DEG below the body's x axis (the Tello: 10.5; "
        f"with --keep-mount, replaces its tilt), {TILT_DEG}",
    )


# ----------------------------------------------------------------------------------- options


def board_from_args(args: argparse.Namespace) -> Board:
    if args.chessboard is not None:
        for option, value in (("--marker", args.marker), ("--dictionary", args.dictionary)):
            if value is not None:
                raise ConfigError(f"{option}: only for a ChArUco board (--charuco)")
        if args.legacy_pattern:
            raise ConfigError("--legacy-pattern: only for a ChArUco board (--charuco)")
        cols, rows = args.chessboard
        return Board("chessboard", cols, rows, args.square)
    cols, rows = args.charuco
    if args.marker is None:
        raise ConfigError("--marker: a ChArUco board needs its markers' side in metres")
    return Board(
        "charuco", cols, rows, args.square, args.marker, args.dictionary or DEFAULT_DICTIONARY, args.legacy_pattern
    )


def read_mount(path: str) -> Mount:
    """The body_T_cam section of a camera file (checked by ``load_camera`` first)."""
    from tellonav.camera import load_camera

    try:
        load_camera(path)
    except (ConfigError, InputError) as e:
        raise ConfigError(f"--keep-mount: {e}") from None
    f = Fields(read_yaml(path, "camera file"), path)
    if not f.has("body_T_cam"):
        raise ConfigError(f"--keep-mount: {path} has no body_T_cam section to keep")
    b = f.sub("body_T_cam")
    t = b.floats("translation_m", 3, [0.0, 0.0, 0.0], within=MOUNT_OFFSET_M)
    translation = (t[0], t[1], t[2])
    if b.has("rpy_deg"):
        r = b.floats("rpy_deg", 3, within=ANGLE_DEG)
        return Mount(translation, None, (r[0], r[1], r[2]), path)
    return Mount(translation, b.float("tilt_down_deg", 0.0, within=TILT_DEG), None, path)


def mount_from_args(args: argparse.Namespace) -> Mount | None:
    mount = read_mount(args.keep_mount) if args.keep_mount else None
    if args.body_tilt_deg is None:
        return mount
    if mount is not None and mount.rpy_deg is not None:
        raise ConfigError(
            f"--body-tilt-deg: {args.keep_mount}'s body_T_cam gives rpy_deg, not a tilt: edit that file instead"
        )
    translation = mount.translation_m if mount is not None else (0.0, 0.0, 0.0)
    source = f"{mount.source}'s translation, " if mount is not None else ""
    return Mount(translation, float(args.body_tilt_deg), None, f"{source}--body-tilt-deg {args.body_tilt_deg:g}")


def check_out(path: str) -> None:
    from tellonav.tools.markers_cli import check_writable

    if Path(path).suffix.lower() not in (".yaml", ".yml"):
        raise ConfigError(f"--out: {path} must end in .yaml or .yml (a camera file)")
    check_writable(path)


# ----------------------------------------------------------------------------------- the pictures


@dataclass(frozen=True, eq=False)
class Picture:
    index: int  # position in the input (image number, decoded frame number)
    label: str  # for the report: a file name, or "frame N"
    image: np.ndarray


class Source:
    """The pictures of INPUT, which may be read twice (``only``: just those indices)."""

    def __init__(self, path: Path, every: int) -> None:
        if not path.exists():
            raise InputError(f"{path}: no such file or folder")
        self.path = path
        self.every = every
        self.files: list[Path] = []
        if path.is_dir():
            self.kind = "images"
            self.files = image_files(path)
            return
        suffix = path.suffix.lower()
        if suffix in LOG_SUFFIXES:
            self.kind = "log"
        elif suffix in VIDEO_SUFFIXES:
            self.kind = "video"
        elif suffix in IMAGE_SUFFIXES:
            raise InputError(f"{path}: one image cannot calibrate a camera: give the folder of the views")
        else:
            raise InputError(
                f"{path}: unknown input type {suffix or '(no suffix)'!r}: expected a folder of images, a video "
                f"({', '.join(sorted(VIDEO_SUFFIXES))}) or a flight log (.mcap)"
            )

    def pictures(self, only: set[int] | None = None) -> Iterator[Picture]:
        if self.kind == "images":
            yield from self._images(only)
        elif self.kind == "video":
            yield from self._video(only)
        else:
            yield from self._log(only)

    def _wanted(self, index: int, only: set[int] | None) -> bool:
        return index in only if only is not None else index % self.every == 0

    def _images(self, only: set[int] | None) -> Iterator[Picture]:
        for i, f in enumerate(self.files):
            if self._wanted(i, only):
                yield Picture(i, f.name, read_image(f, gray=True))

    def _video(self, only: set[int] | None) -> Iterator[Picture]:
        import av

        fmt = "h264" if self.path.suffix.lower() in (".h264", ".264") else None
        try:
            container = av.open(str(self.path), format=fmt)
        except (av.FFmpegError, OSError, ValueError) as e:
            raise InputError(f"{self.path}: cannot open the video: {' '.join(str(e).split())}") from None
        n = 0
        last = max(only) if only else None
        try:
            if not container.streams.video:
                raise InputError(f"{self.path}: the file has no video stream")
            try:
                for frame in container.decode(container.streams.video[0]):
                    if self._wanted(n, only):
                        yield Picture(n, f"frame {n}", frame.to_ndarray(format="gray"))
                    n += 1
                    if last is not None and n > last:
                        break
            except av.FFmpegError as e:
                if n == 0:
                    raise InputError(f"{self.path}: the video has no decodable picture ({e})") from None
                log.warning("%s: decoding stopped after %d frames: %s", self.path, n, e)
        finally:
            container.close()
        if n == 0:
            raise InputError(f"{self.path}: the video has no decodable picture")

    def _log(self, only: set[int] | None) -> Iterator[Picture]:
        import cv2

        from tellonav.log import topics
        from tellonav.log.reader import open_log
        from tellonav.messages import AccessUnit
        from tellonav.tello.video import H264Decoder

        decoder = H264Decoder()  # the driver's: it resumes at keyframes after damage, as in flight
        n = 0
        first_ns: int | None = None
        last = max(only) if only else None
        with open_log(self.path) as flight:
            for msg in flight.messages([topics.VIDEO]):
                unit = msg.payload
                if not isinstance(unit, AccessUnit):
                    continue
                for frame in decoder.decode(unit):
                    first_ns = unit.stamp_ns if first_ns is None else first_ns
                    if self._wanted(n, only):
                        t = (unit.stamp_ns - first_ns) / 1e9
                        yield Picture(n, f"frame {n} ({t:.2f} s)", cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY))
                    n += 1
                if last is not None and n > last:
                    break
        if n == 0:
            raise InputError(f"{self.path}: the flight log has no decodable video on {topics.VIDEO}")

    def describe(self, pictures: int) -> str:
        what = {"images": "image", "video": "video frame", "log": "flight-log video frame"}[self.kind]
        every = f", every {self.every}th looked at" if self.every > 1 else ""
        return f"{self.path} ({pictures} {what}{'s' * (pictures != 1)}{every})"


# ----------------------------------------------------------------------------------- the run


@dataclass(frozen=True)
class Found:
    """What a pass over the pictures found: the views with the board (their input indices, labels and
    detections) and the labels of the pictures without it."""

    size: tuple[int, int]
    looked: int
    indices: list[int]
    labels: list[str]
    detections: list[Detection]
    missing: list[str]


def find_boards(source: Source, detector: BoardDetector) -> Found:
    size: tuple[int, int] | None = None
    first_label = ""
    indices: list[int] = []
    labels: list[str] = []
    detections: list[Detection] = []
    missing: list[str] = []
    looked = 0
    for picture in source.pictures():
        h, w = picture.image.shape[:2]
        if size is None:
            size, first_label = (w, h), picture.label
        elif (w, h) != size:
            raise InputError(
                f"{source.path}: {picture.label} is {w}x{h} but {first_label} is {size[0]}x{size[1]}: every view "
                "must come from one camera at one resolution"
            )
        looked += 1
        if looked % 500 == 0:
            log.info("%d pictures looked at, the board found in %d", looked, len(detections))
        found = detector.detect(picture.image)
        if found is None:
            missing.append(picture.label)
        else:
            indices.append(picture.index)
            labels.append(picture.label)
            detections.append(found)
    assert size is not None  # a Source yields a picture or raises
    if not detections:
        board = detector.board
        if board.kind == "chessboard":
            hint = "--chessboard counts inner corners, COLSxROWS"
        else:
            hint = f"--charuco counts squares, COLSxROWS; is --dictionary {board.dictionary} the board's?"
        raise InputError(f"{source.path}: no {board.short()} found in any of {looked} pictures ({hint})")
    return Found(size, looked, indices, labels, detections, missing)


def _check_result(cal: Calibration) -> None:
    for name, v in (("fx", cal.fx), ("fy", cal.fy)):
        if v not in FOCAL_PX:
            raise InputError(
                f"the calibration came out unusable ({name} = {v:g} px): the views are too few or too alike"
            )
    for name, v, side in (("cx", cal.cx, cal.width), ("cy", cal.cy, cal.height)):
        if not 0 <= v <= side:
            raise InputError(
                f"the calibration came out unusable ({name} = {v:g} px, outside the image): the views are too few "
                "or too alike"
            )
    bad = [v for v in cal.D if v not in DISTORTION]
    if bad:
        raise InputError(f"the calibration came out unusable (a distortion coefficient of {bad[0]:g})")


@dataclass(frozen=True)
class Outcome:
    source: str  # INPUT described
    board: Board
    found: Found
    selection: Selection
    calibration: Calibration
    markers_first: Calibration | None  # ChArUco: the markers' calibration the corners were found again with
    mount_text: str


def run(args: argparse.Namespace) -> int:
    from tellonav.camera import load_camera
    from tellonav.tools.calibration import calibrate, calibrate_markers
    from tellonav.tools.calibration_views import select_views
    from tellonav.tools.calibration_yaml import camera_yaml, header_lines
    from tellonav.tools.markers_cli import write_atomically

    board = board_from_args(args)
    selection_options = SelectionOptions(args.blur_ratio, args.min_difference, args.max_views)
    options = CalibrationOptions(fix_aspect=args.fix_aspect)
    check_out(args.out)
    mount = mount_from_args(args)
    source = Source(Path(args.input), args.every)
    detector = BoardDetector(board, args.subpix_window)

    found = find_boards(source, detector)
    selection = select_views(board, found.detections, found.size, selection_options, found.labels)
    kept = list(selection.kept)
    if len(kept) < args.min_views:
        why = ", ".join(
            f"{n} {kind}" for kind, n in (
                ("blurred", selection.count("blurred")), ("near-duplicates", selection.count("duplicate")),
            ) if n
        )  # fmt: skip
        raise InputError(
            f"{source.path}: only {len(kept)} usable view{'s' * (len(kept) != 1)} of the {board.short()} "
            f"({len(found.detections)} found{', rejected: ' + why if why else ''}), fewer than --min-views "
            f"{args.min_views}"
        )
    used = [found.detections[i] for i in kept]
    first = None
    if board.kind == "charuco":
        first = calibrate_markers(detector, used, found.size, options)
        if first is not None:
            position = {found.indices[i]: k for k, i in enumerate(kept)}
            for picture in source.pictures(set(position)):
                k = position[picture.index]
                used[k] = detector.refine(picture.image, used[k], first.K, first.D)
    cal = calibrate(board, used, found.size, options)
    _check_result(cal)

    if mount is None:
        mount_text = "none given (level, at the body's origin: --keep-mount FROM.yaml or --body-tilt-deg to give it)"
    else:
        mount_text = f"from {mount.source}"
    labels = found.labels
    header = header_lines(
        made=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        input_text=f"{source.describe(found.looked)}, the board found in {len(found.detections)}",
        board_text=board.describe(),
        used=[labels[i] for i in kept],
        rejected=[f"{labels[r.view]} {r.kind}" for r in selection.rejected],
        calibration=cal,
        view_errors=[f"{labels[i]} {e:.3f}" for i, e in zip(kept, cal.view_rms_px, strict=True)],
        mount_text=mount_text,
    )
    write_atomically(args.out, camera_yaml(cal, args.name or Path(args.out).stem, header, mount).encode("utf-8"))
    load_camera(args.out)  # what every --camera reads: it must read this back

    outcome = Outcome(source.describe(found.looked), board, found, selection, cal, first, mount_text)
    print("\n".join(report_lines(outcome)))
    print(f"wrote {args.out}")
    return 0


def report_lines(o: Outcome) -> list[str]:
    """What was used, what was rejected and why, and the result."""
    found, cal, labels, kept = o.found, o.calibration, o.found.labels, list(o.selection.kept)
    out = [f"tellonav calibrate: {o.source}: the {o.board.short()} found in {len(found.detections)}"]
    if found.missing:
        shown = ", ".join(found.missing[:MISSING_SHOWN]) + (", ..." if len(found.missing) > MISSING_SHOWN else "")
        out.append(f"  no board found in {len(found.missing)}: {shown}")
    width = max(12, *(len(labels[i]) for i in kept))
    window = o.board.kind == "chessboard"
    out.append(f"  {'view':<{width}}  corners  edges px{'  window px' if window else ''}  error px")
    for i, e in zip(kept, cal.view_rms_px, strict=True):
        d = found.detections[i]
        w = f"  {d.subpix_window_px:>9d}" if window else ""
        out.append(f"  {labels[i]:<{width}}  {d.count:>7d}  {d.edge_width_px:>8.2f}{w}  {e:>8.3f}")
    for r in o.selection.rejected:
        out.append(f"  rejected {labels[r.view]}: {r.reason}")
    flags = f" ({', '.join(cal.flags)})" if cal.flags else ""
    out.append(f"used {len(kept)} views, {cal.corners} corners: RMS reprojection error {cal.rms_px:.4f} px{flags}")
    s = cal.std
    out.append(
        f"  fx {cal.fx:.3f} ± {s[0]:.2f}  fy {cal.fy:.3f} ± {s[1]:.2f}  cx {cal.cx:.3f} ± {s[2]:.2f}  "
        f"cy {cal.cy:.3f} ± {s[3]:.2f} px ({cal.width}x{cal.height})"
    )
    out.append("  distortion k1 k2 p1 p2 k3: " + " ".join(f"{v:.5f}" for v in cal.D))
    if o.markers_first is not None:
        out.append(
            "  (ChArUco corners found again from each board pose under the markers' calibration, "
            f"fx {o.markers_first.fx:.1f}, as OpenCV's calibrate_camera_charuco does)"
        )
    median = float(np.median(cal.view_rms_px))
    for i, e in zip(kept, cal.view_rms_px, strict=True):
        if median > 0 and e > HIGH_VIEW_ERROR * median:
            out.append(
                f"  note: {labels[i]}'s error {e:.3f} px is over {HIGH_VIEW_ERROR:g} x the median {median:.3f} px: "
                "look at it (a board that moved or bent, a misdetection)"
            )
    if math.isfinite(s[0]) and s[0] > 0.01 * cal.fx:
        out.append(
            f"  note: fx is known only to ± {100 * s[0] / cal.fx:.1f} %: more views, at more angles and across the "
            "whole picture, would pin it down"
        )
    out.append(f"  body_T_cam: {o.mount_text}")
    return out


__all__ = ["Found", "Outcome", "Source", "board_from_args", "find_boards", "read_mount", "register", "run"]
