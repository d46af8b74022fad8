"""``tellonav report``'s MP4 (the edge): the log's camera video with the detected markers outlined, beside
the path growing in 3-D (:mod:`tellonav.tools.report_panel`).

The log's ``/tello/video`` access units are decoded with the driver's decoder
(:class:`tellonav.tello.video.H264Decoder`, which starts at a keyframe); each picture keeps its unit's log
stamp and is written with that stamp as its presentation time, so the MP4 lasts as long as the flight's
video and a dropped frame stays a gap rather than shortening it. The nominal frame rate is the median
interval's (:func:`tellonav.tools.report.video_rate_hz`). Encoded with libx264 when PyAV has it, else
FFmpeg's mpeg4.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from tellonav.errors import ConfigError, InputError
from tellonav.geometry import Transform
from tellonav.tools.report import FlightRecords, FrameMarks, MapMarker, marks_at, video_rate_hz
from tellonav.tools.report_panel import PanelView, draw_marks, draw_panel, fit_view, panel_background, put_text
from tellonav.tools.trajectory import NS_PER_S, Trajectory

CODECS = ("libx264", "h264", "mpeg4")
TIME_BASE = Fraction(1, 90_000)  # MPEG's clock: a frame's time to 11 µs
PANEL_PX = 540  # the output's height; the camera is scaled to it, the 3-D panel is square
POSE_STALE_NS = NS_PER_S  # the drone is drawn only while its pose is this fresh


@dataclass(frozen=True)
class VideoResult:
    path: Path
    frames: int
    duration_s: float
    fps: float
    codec: str
    size: tuple[int, int]  # (width, height) px
    detections_from: str  # "log" or "detector"


def pick_codec() -> str:
    """The first of CODECS that this PyAV can encode."""
    import av

    for name in CODECS:
        try:
            av.codec.Codec(name, "w")
            return name
        except (av.codec.codec.UnknownCodecError, ValueError):  # type: ignore[attr-defined]
            continue
    raise ConfigError(f"this PyAV can encode none of {', '.join(CODECS)}: cannot write the MP4")


@dataclass(frozen=True, eq=False)
class PathOverlay:
    """The path the panel draws: ``estimate`` (world_T_body, what ``label`` names) and ``truth_m`` (N, 3) in the
    estimate's world at ``truth_stamps_ns`` on the log's clock (the truth's own stamps minus the offset),
    either may be None."""

    estimate: Trajectory | None
    truth_stamps_ns: np.ndarray | None
    truth_m: np.ndarray | None
    label: str = "SLAM estimate"


def _so_far(stamps_ns: np.ndarray, stamp_ns: int) -> int:
    return int(np.searchsorted(stamps_ns, stamp_ns, side="right"))


def write_video(
    log_path: Path,
    out: Path,
    records: FlightRecords,
    overlay: PathOverlay,
    markers: tuple[MapMarker, ...],
    *,
    t0_ns: int,
    title: str,
    detect: Callable[[np.ndarray, int], FrameMarks] | None = None,
) -> VideoResult:
    """Write ``out`` (MP4) from the video of ``log_path``; ``detect(image, stamp_ns)`` finds the markers
    of each picture when ``records`` has no detections."""
    import av

    from tellonav.log.reader import open_log
    from tellonav.tello.video import H264Decoder

    codec = pick_codec()
    fps = video_rate_hz(records.video_stamps_ns)
    est = overlay.estimate
    path_m = est.positions_m if est is not None else np.zeros((0, 3))
    every = [path_m, *(k.corners_world() for k in markers)]
    if overlay.truth_m is not None:
        every.append(overlay.truth_m)
    view = fit_view(np.vstack(every), PANEL_PX, PANEL_PX)
    background = panel_background(view, markers, path_m, title=title, truth_m=overlay.truth_m, label=overlay.label)
    by_id = {k.marker_id: k for k in markers}
    det_stamps = np.array([d.stamp_ns for d in records.detections], dtype=np.int64)
    use_log = len(records.detections) > 0 or detect is None
    decoder = H264Decoder()
    frames = 0
    first_pts = last_pts = -1
    container = None
    try:
        container = av.open(str(out), "w", format="mp4")
    except (OSError, av.FFmpegError) as e:
        raise ConfigError(f"--out: cannot write {out}: {e}") from None
    try:
        stream = None
        with open_log(log_path) as log:
            for m in log.messages("/tello/video"):
                for picture in decoder.decode(m.payload):
                    image = picture.image
                    h, w = image.shape[:2]
                    scale = PANEL_PX / h
                    cam_w = round(w * scale / 2) * 2
                    if stream is None:
                        stream = container.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
                        stream.width, stream.height = cam_w + PANEL_PX, PANEL_PX
                        stream.pix_fmt = "yuv420p"
                        stream.time_base = TIME_BASE
                        stream.codec_context.time_base = TIME_BASE
                        if codec != "mpeg4":
                            stream.options = {"preset": "veryfast", "crf": "23"}
                        else:
                            stream.bit_rate = 4_000_000
                    stamp = picture.stamp_ns
                    marks = marks_at(records.detections, det_stamps, stamp) if use_log else detect(image, stamp)  # type: ignore[misc]
                    target = records.control.target_at(stamp) if records.control is not None else None
                    frame = _compose(
                        image,
                        cam_w,
                        scale,
                        marks,
                        target,
                        stamp,
                        t0_ns,
                        view,
                        background,
                        overlay,
                        by_id.get(target) if target is not None else None,
                    )
                    if frame.shape[1] != stream.width:
                        raise InputError(f"{log_path}: the video's picture size changed mid-flight ({w}x{h})")
                    vf = av.VideoFrame.from_ndarray(frame, format="bgr24")
                    pts = round((stamp - t0_ns) / NS_PER_S / TIME_BASE)
                    pts = max(pts, last_pts + 1)  # two pictures of one stamp: keep both, one tick apart
                    first_pts = pts if first_pts < 0 else first_pts
                    vf.pts, vf.time_base = pts, TIME_BASE
                    last_pts = pts
                    for packet in stream.encode(vf):
                        container.mux(packet)
                    frames += 1
        if stream is None:
            raise InputError(f"{log_path}: no picture could be decoded from /tello/video (no keyframe?)")
        for packet in stream.encode(None):
            container.mux(packet)
        size = (stream.width, stream.height)
    finally:
        container.close()
    duration = float((last_pts - first_pts) * TIME_BASE) + 1 / fps
    return VideoResult(out, frames, duration, fps, codec, size, "log" if use_log else "detector")


def _compose(
    image: np.ndarray,
    cam_w: int,
    scale: float,
    marks: FrameMarks | None,
    target: int | None,
    stamp_ns: int,
    t0_ns: int,
    view: PanelView,
    background: np.ndarray,
    overlay: PathOverlay,
    target_marker: MapMarker | None,
) -> np.ndarray:
    import cv2

    # linear: a 0.75 downscale looks alike with area averaging, at a quarter of its cost
    cam = cv2.resize(image, (cam_w, PANEL_PX), interpolation=cv2.INTER_LINEAR)
    draw_marks(cam, marks, target, scale=cam_w / image.shape[1])
    t_s = (stamp_ns - t0_ns) / NS_PER_S
    put_text(cam, f"camera  t {t_s:6.2f} s", (10, 24), 0.6, (0, 0, 0), 1, box=True)
    est = overlay.estimate
    pose: Transform | None = None
    path = np.zeros((0, 3))
    if est is not None:
        n = _so_far(est.stamps_ns, stamp_ns)
        path = est.positions_m[:n]
        if n and stamp_ns - int(est.stamps_ns[n - 1]) <= POSE_STALE_NS:
            pose = Transform.from_quat_xyzw(est.quat_xyzw[n - 1], est.positions_m[n - 1])
    truth = None
    if overlay.truth_m is not None and overlay.truth_stamps_ns is not None:
        truth = overlay.truth_m[: _so_far(overlay.truth_stamps_ns, stamp_ns)]
    caption = f"t {t_s:6.2f} s" + (f"   target marker {target}" if target is not None else "")
    panel = draw_panel(background, view, path, pose, truth_m=truth, target=target_marker, caption=caption)
    return np.hstack([cam, panel])


__all__ = ["CODECS", "PathOverlay", "VideoResult", "pick_codec", "write_video"]
