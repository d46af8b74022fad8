"""Offline inputs for map building: one stream of :class:`InputFrame` from whatever the user has.

INPUT may be

* an MCAP flight log (``.mcap``): H.264 access units of ``/tello/video`` decoded with PyAV, stamped with
  their log stamps, and the ``/tello/state`` packets, all in log-time order;
* a video file (``.mp4 .avi .mkv .mov .h264 .264``): decoded with PyAV, stamp = index / fps;
* a folder of images, or one image (``.png .jpg .jpeg .bmp .tif .tiff .webp``): sorted by file name,
  stamp = index / fps;
* a CSV of another detector's corners, ``stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3`` (stamps in seconds,
  corners in distorted pixels, OpenCV order TL, TR, BR, BL), grouped by stamp into ``FrameDetections``.

Every unusable input raises :class:`InputError` naming the file (and the line, for a CSV). Parsing is
pure (:func:`parse_detections_csv`, :func:`parse_marker_sizes`); reading files and decoding video is the
edge (:func:`open_input`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from slam.types import FrameDetections
from tellonav.camera import CameraModel
from tellonav.errors import InputError
from tellonav.messages import AccessUnit, TelloState

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"})
VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mkv", ".mov", ".webm", ".h264", ".264"})
LOG_SUFFIXES = frozenset({".mcap"})
CSV_SUFFIXES = frozenset({".csv"})
CSV_HEADER = ("stamp", "tag_id", "x0", "y0", "x1", "y1", "x2", "y2", "x3", "y3")
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True, eq=False)
class InputFrame:
    """One step of an input. ``image`` BGR uint8 or None; ``detections`` only for detection inputs (CSV);
    ``state`` only for flight-log state packets. ``stamp_ns``: the frame's time, integer ns."""

    stamp_ns: int
    image: np.ndarray | None = None
    detections: FrameDetections | None = None
    state: TelloState | None = None


def parse_marker_sizes(text: str) -> dict[int, float]:
    """``"3=0.15,7=0.2"`` -> ``{3: 0.15, 7: 0.2}`` (metres); InputError on a bad item, an id given twice or a
    size outside :data:`tellonav.course.MARKER_SIZE` (1 cm..2 m)."""
    from tellonav.course import MARKER_SIZE

    out: dict[int, float] = {}
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        if "=" not in item:
            raise InputError(f"marker sizes: {item!r} is not ID=SIZE_M (e.g. 3=0.15)")
        k, v = (s.strip() for s in item.split("=", 1))
        try:
            mid, size = int(k), float(v)
        except ValueError as e:
            raise InputError(f"marker sizes: {item!r} is not ID=SIZE_M (e.g. 3=0.15)") from e
        if mid < 0:
            raise InputError(f"marker sizes: id must be >= 0 in {item!r}")
        if size not in MARKER_SIZE:
            raise InputError(f"marker sizes: size of id {mid} {MARKER_SIZE.requirement()}, got {v}")
        if mid in out:
            raise InputError(f"marker sizes: id {mid} is given twice ({mid}={out[mid]:g} and {item})")
        out[mid] = size
    return out


def stamp_ns_of_index(index: int, fps: float) -> int:
    """Stamp of frame ``index`` at ``fps`` frames per second, integer ns (exact for integer fps)."""
    return round(index * _NS_PER_S / fps)


def seconds_to_ns(text: str) -> int:
    """Decimal seconds as text -> integer ns, without float rounding (``"1560889276.319019794"``)."""
    try:
        d = Decimal(text.strip())
    except InvalidOperation as e:
        raise ValueError(f"not a number: {text!r}") from e
    if not d.is_finite():
        raise ValueError(f"not a finite number: {text!r}")
    return int((d * _NS_PER_S).to_integral_value())


# --- CSV of corner detections (pure) -----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CornerFrame:
    """The corners of one stamp of a detections CSV: ``corners_by_id[id]`` is (4, 2) pixels."""

    stamp_ns: int
    corners_by_id: Mapping[int, np.ndarray]


def parse_detections_csv(text: str, source: str) -> list[CornerFrame]:
    """Rows ``stamp,tag_id,x0,y0,...,x3,y3`` grouped by stamp, sorted by stamp. A header row is optional.

    Blank lines and lines starting with ``#`` are skipped. A bad row raises InputError ``source:line: why``.
    """
    groups: dict[int, dict[int, np.ndarray]] = {}
    first_line: dict[tuple[int, int], int] = {}
    rows = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        if rows == 0 and parts and parts[0].lower() == "stamp":
            if tuple(p.lower() for p in parts) != CSV_HEADER:
                raise InputError(f"{source}:{lineno}: header must be {','.join(CSV_HEADER)}, got {line!r}")
            rows = -1  # header seen; no second header allowed
            continue
        rows = max(rows, 0) + 1
        if len(parts) != 10:
            raise InputError(f"{source}:{lineno}: expected 10 comma-separated fields "
                             f"(stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3), got {len(parts)}")
        try:
            stamp_ns = seconds_to_ns(parts[0])
        except ValueError as e:
            raise InputError(f"{source}:{lineno}: stamp: {e}") from e
        try:
            tag_id = int(parts[1])
        except ValueError as e:
            raise InputError(f"{source}:{lineno}: tag_id: not a whole number: {parts[1]!r}") from e
        if tag_id < 0:
            raise InputError(f"{source}:{lineno}: tag_id: must be >= 0, got {tag_id}")
        try:
            xy = np.array([float(p) for p in parts[2:]], dtype=np.float64)
        except ValueError as e:
            raise InputError(f"{source}:{lineno}: corners: not a number in {parts[2:]}") from e
        if not np.all(np.isfinite(xy)):
            raise InputError(f"{source}:{lineno}: corners: must be finite, got {parts[2:]}")
        frame = groups.setdefault(stamp_ns, {})
        if tag_id in frame:
            raise InputError(f"{source}:{lineno}: tag {tag_id} appears twice at stamp {parts[0]} "
                             f"(first on line {first_line[(stamp_ns, tag_id)]})")
        first_line[(stamp_ns, tag_id)] = lineno
        frame[tag_id] = xy.reshape(4, 2)
    if not groups:
        raise InputError(f"{source}: no detections (the CSV has no data rows)")
    return [CornerFrame(s, groups[s]) for s in sorted(groups)]


# --- sources (edge) -----------------------------------------------------------------------------------


def input_kind(path: Path) -> str:
    """``log``, ``video``, ``images``, ``image`` or ``csv`` for ``path``; InputError if none fits."""
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        return "images"
    suffix = path.suffix.lower()
    if suffix in LOG_SUFFIXES:
        return "log"
    if suffix in CSV_SUFFIXES:
        return "csv"
    if suffix in IMAGE_SUFFIXES:
        return "image"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    raise InputError(
        f"{path}: unknown input type {suffix or '(no suffix)'!r}: expected a flight log (.mcap), a video "
        f"({', '.join(sorted(VIDEO_SUFFIXES))}), an image or a folder of images, or a detections CSV"
    )


def image_files(folder: Path) -> list[Path]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: the folder has no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    return files


def read_image(path: Path, *, gray: bool = False) -> np.ndarray:
    """The image at ``path``, BGR (or one channel with ``gray``); InputError naming the file when it cannot
    be read."""
    import cv2

    # A damaged file makes OpenCV's decoder log its own lines to stderr; the InputError below says it once.
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if img is None or img.size == 0:
        raise InputError(f"{path}: cannot read the image (missing, truncated or not an image)")
    return img


def iter_images(paths: list[Path], fps: float) -> Iterator[InputFrame]:
    for i, p in enumerate(paths):
        yield InputFrame(stamp_ns_of_index(i, fps), image=read_image(p))


def iter_video(path: Path, fps: float) -> Iterator[InputFrame]:
    """Decoded frames of a video file, BGR, stamp = index / fps. InputError if nothing decodes."""
    import av

    fmt = "h264" if path.suffix.lower() in (".h264", ".264") else None
    try:
        container = av.open(str(path), format=fmt)
    except (av.FFmpegError, OSError, ValueError) as e:
        raise InputError(f"{path}: cannot open the video: {e}") from e
    n = 0
    try:
        if not container.streams.video:
            raise InputError(f"{path}: the file has no video stream")
        stream = container.streams.video[0]
        try:
            for frame in container.decode(stream):
                yield InputFrame(stamp_ns_of_index(n, fps), image=frame.to_ndarray(format="bgr24"))
                n += 1
        except av.FFmpegError as e:
            if n == 0:
                raise InputError(f"{path}: the video contains no decodable picture ({e})") from e
            # a damaged tail after good frames: keep what decoded (real Tello captures end mid-frame)
    finally:
        container.close()
    if n == 0:
        raise InputError(f"{path}: the video contains no decodable picture")


def iter_log(path: Path) -> Iterator[InputFrame]:
    """Video frames and state packets of a flight log, in log-time order."""
    from tellonav.log import topics
    from tellonav.log.reader import open_log
    from tellonav.tello.video import H264Decoder

    decoder = H264Decoder()  # the driver's: same keyframe resync rules as a live flight
    pictures = 0
    with open_log(path) as log:
        for msg in log.messages([topics.VIDEO, topics.STATE]):
            payload = msg.payload
            if isinstance(payload, AccessUnit):
                for frame in decoder.decode(payload):
                    pictures += 1
                    yield InputFrame(payload.stamp_ns, image=frame.image)
            elif isinstance(payload, TelloState):
                yield InputFrame(payload.stamp_ns, state=payload)
    if pictures == 0:
        raise InputError(f"{path}: the flight log has no decodable video on {topics.VIDEO}")


def iter_csv(
    path: Path, camera: CameraModel, detector_config: object | None = None
) -> Iterator[InputFrame]:
    """FrameDetections from a corners CSV (pose candidates, border rule and sizes from the detector)."""
    from slam.detect import detections_from_corners

    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read the CSV: {e}") from e
    frames = parse_detections_csv(text, str(path))
    image_size = csv_image_size(camera, frames)
    for f in frames:
        det = detections_from_corners(f.corners_by_id, camera, f.stamp_ns, image_size, detector_config)
        yield InputFrame(f.stamp_ns, detections=det)


def csv_image_size(camera: CameraModel, frames: list[CornerFrame]) -> tuple[int, int]:
    """The image size for the border rule: the camera file's, else twice the principal point."""
    if camera.width > 0 and camera.height > 0:
        return camera.width, camera.height
    return round(2 * camera.cx), round(2 * camera.cy)


def open_input(
    path: str | os.PathLike[str],
    *,
    fps: float = 30.0,
    camera: CameraModel | None = None,
    detector_config: object | None = None,
) -> Iterator[InputFrame]:
    """The frames of INPUT ``path`` (see module doc). ``camera`` and ``detector_config`` serve the CSV.

    Checks that the input exists and is of a known kind before returning; decoding errors surface while
    iterating, as InputError.
    """
    p = Path(path)
    if not fps > 0:
        raise InputError(f"fps must be > 0, got {fps}")
    kind = input_kind(p)
    if kind == "images":
        return iter_images(image_files(p), fps)
    if kind == "image":
        if not os.access(p, os.R_OK):
            raise InputError(f"{p}: cannot read the image (permission denied)")
        return iter_images([p], fps)
    if kind == "video":
        return iter_video(p, fps)
    if kind == "log":
        return iter_log(p)
    if camera is None:
        raise InputError(f"{p}: a detections CSV needs the camera (to compute marker poses)")
    return iter_csv(p, camera, detector_config)


def detect_ahead(
    frames: Iterable[InputFrame],
    camera: CameraModel,
    detector_config: object,
    workers: int = 2,
    ahead: int = 16,
) -> Iterator[InputFrame]:
    """The frames of ``frames``, in order, with their markers already detected on ``workers`` threads.

    Decoding (PyAV) and detection (OpenCV) release the GIL, so this runs them beside the estimator the
    caller drives: on two cores a long video builds nearly twice as fast. Frames that carry no image, or
    already carry detections, pass through. Each worker has its own detector.
    """
    import threading
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from slam.detect import MarkerDetector
    from tellonav.camera import check_image_size as _check_image_size

    local = threading.local()
    sized: list[CameraModel] = []

    def detect(item: InputFrame) -> InputFrame:
        det = getattr(local, "detector", None)
        if det is None:
            det = local.detector = MarkerDetector(detector_config)  # type: ignore[arg-type]
        return InputFrame(item.stamp_ns, item.image, det.detect(item.image, sized[0], item.stamp_ns), item.state)

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="detect") as pool:
        queue: deque = deque()
        for item in frames:
            if item.image is not None and item.detections is None:
                if not sized:
                    sized.append(_check_image_size(camera, item.image))
                elif item.image.shape[:2] != (sized[0].height, sized[0].width):
                    _check_image_size(sized[0], item.image)  # raises with the sizes in the message
                queue.append(pool.submit(detect, item))
            else:
                queue.append(item)
            while len(queue) > ahead:
                head = queue.popleft()
                yield head if isinstance(head, InputFrame) else head.result()
        while queue:
            head = queue.popleft()
            yield head if isinstance(head, InputFrame) else head.result()
