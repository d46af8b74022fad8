"""``tellonav report``'s pure core: the series a flight report draws, built from a flight log's messages.

No I/O and no clock: the edge (:mod:`tellonav.tools.report_cli`) reads the files and hands their decoded
messages (``tellonav.log.reader.LogMessage``: ``topic``, ``log_time_ns``, ``payload``) to
:func:`collect`, which sorts out what the report needs:

- the SLAM's marker map (``/slam/map``, ``world_T_marker`` and each marker's 6x6 covariance, rotation
  (rad) then translation (m) in the marker frame) as :class:`MapMarker` with its position covariance
  turned into the world's axes, and how each marker's position uncertainty shrank over the flight;
- the detections of every frame (``/slam/detections``: corners in pixels, OpenCV's order);
- the controller's status and events (``/control/status``, ``/control/event``): its error (x, y, z in
  metres, yaw in degrees, the thesis's: target minus marker in the camera frame), its target marker,
  and the hand-offs;
- the stamps of the video's access units (``/tello/video``), for the video's frame rate.

Every time is an integer ns stamp on the log's clock; the figures count seconds from one ``t0_ns``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tellonav.course import Course
from tellonav.errors import InputError
from tellonav.geometry import Transform
from tellonav.tools.evaluation import Evaluation
from tellonav.tools.trajectory import NS_PER_S, Trajectory

MAP_TOPIC = "/slam/map"
DETECTIONS_TOPIC = "/slam/detections"
VIDEO_TOPIC = "/tello/video"
CONTROL_STATUS_TOPIC = "/control/status"
CONTROL_EVENT_TOPIC = "/control/event"
CONTROL_SUMMARY_TOPIC = "/control/summary"
REPORT_TOPICS = (
    MAP_TOPIC,
    DETECTIONS_TOPIC,
    VIDEO_TOPIC,
    CONTROL_STATUS_TOPIC,
    CONTROL_EVENT_TOPIC,
    CONTROL_SUMMARY_TOPIC,
)
# A marker whose position 1-sigma is below this is the graph's gauge (the first marker seen, held by a tight
# prior): the map's covariances are relative to it, so it reads as certain.
ANCHOR_SIGMA_M = 1e-5
# The controller's events drawn as vertical lines: a new target, and the end marker reached.
HANDOFF_KINDS = ("handoff", "end")


@dataclass(frozen=True, eq=False)
class MapMarker:
    """A marker of the map (or of the course): ``world_T_marker``, its side ``size_m`` (m) and, when the map
    has one, ``position_cov_world_m2``: the 3x3 covariance of its position in the world's axes (m²)."""

    marker_id: int
    size_m: float
    world_T_marker: Transform
    position_cov_world_m2: np.ndarray | None = None

    @property
    def sigma_world_m(self) -> np.ndarray | None:
        """1-sigma of the position along world x, y, z (m), or None without a covariance."""
        if self.position_cov_world_m2 is None:
            return None
        return np.sqrt(np.clip(np.diag(self.position_cov_world_m2), 0.0, None))

    def corners_world(self) -> np.ndarray:
        """(4, 3) corners in the world (m), OpenCV's order: top-left, top-right, bottom-right, bottom-left of
        the printed image (marker x right, y up)."""
        h = self.size_m / 2
        local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return self.world_T_marker.apply(local)

    def axes_world(self, length_m: float) -> np.ndarray:
        """(4, 3): the centre, then the tips of the marker's x, y and z axes ``length_m`` long (world, m)."""
        local = np.vstack([np.zeros(3), np.eye(3) * length_m])
        return self.world_T_marker.apply(local)


@dataclass(frozen=True, eq=False)
class SigmaSeries:
    """One marker's position 1-sigma (world x, y, z, m) in every map that held it, at ``stamps_ns``."""

    marker_id: int
    stamps_ns: np.ndarray
    sigma_m: np.ndarray  # (N, 3)


@dataclass(frozen=True, eq=False)
class Mark:
    """One detected marker in a picture: ``corners_px`` (4, 2) in OpenCV's order."""

    marker_id: int
    corners_px: np.ndarray


@dataclass(frozen=True)
class FrameMarks:
    """The markers detected in the picture of ``stamp_ns``."""

    stamp_ns: int
    marks: tuple[Mark, ...]


@dataclass(frozen=True, eq=False)
class ControlSeries:
    """The controller's status at ``stamps_ns``: ``error`` (N, 4): x, y, z (m), yaw (deg), NaN while it has
    none; ``target_id`` (N,): the marker it flies to."""

    stamps_ns: np.ndarray
    error: np.ndarray
    target_id: np.ndarray

    def target_at(self, stamp_ns: int) -> int | None:
        """The target of the newest status at or before ``stamp_ns`` (None before the first)."""
        i = int(np.searchsorted(self.stamps_ns, stamp_ns, side="right")) - 1
        return int(self.target_id[i]) if i >= 0 else None


@dataclass(frozen=True)
class Handoff:
    """A controller event drawn on the time axes: ``kind`` handoff (a new target) or end."""

    stamp_ns: int
    marker_id: int
    kind: str


@dataclass(frozen=True, eq=False)
class FlightRecords:
    """What :func:`collect` found in a flight's logs; an empty tuple or None where the logs lack it."""

    markers: tuple[MapMarker, ...]
    map_has_covariance: bool
    sigma: tuple[SigmaSeries, ...]
    detections: tuple[FrameMarks, ...]
    video_stamps_ns: np.ndarray
    control: ControlSeries | None
    handoffs: tuple[Handoff, ...]
    control_summary: dict[str, Any] | None
    notes: tuple[str, ...] = field(default=())


def marker_from_wire(d: dict[str, Any], where: str) -> MapMarker:
    """A marker of a ``tellonav.map`` message (slam/wire.py), its covariance in the world's axes; a
    covariance of zeros (a method that keeps none) is None."""
    try:
        world_T_marker = Transform.from_quat_xyzw(d["orientation_xyzw"], d["position_m"])
        cov = np.asarray(d["covariance"], dtype=np.float64).reshape(6, 6)
        marker_id, size_m = int(d["id"]), float(d["size_m"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(
            f"{where}: not a map marker (id, size_m, position_m, orientation_xyzw, 36 covariance numbers): {e}"
        ) from None
    position = cov[3:, 3:]
    if not np.all(np.isfinite(position)) or not np.any(np.diag(position) > 0):
        return MapMarker(marker_id, size_m, world_T_marker)
    # the covariance is of a right perturbation: the position's is in the marker's axes
    R = world_T_marker.R
    return MapMarker(marker_id, size_m, world_T_marker, R @ position @ R.T)


def markers_from_course(course: Course) -> tuple[MapMarker, ...]:
    """The course's markers where they truly are (no covariance): for a log without a map."""
    return tuple(MapMarker(m.marker_id, m.size_m, m.world_T_marker) for m in course.markers)


def frame_marks(payload: dict[str, Any], stamp_ns: int, where: str) -> FrameMarks:
    """The detections of a ``tellonav.detections`` message."""
    try:
        marks = tuple(
            Mark(int(k["id"]), np.asarray(k["corners_px"], dtype=np.float64).reshape(4, 2))
            for k in payload.get("markers", [])
        )
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{where}: a /slam/detections message at {stamp_ns} ns is not readable: {e}") from None
    return FrameMarks(stamp_ns, marks)


def _control_series(statuses: list[tuple[int, dict[str, Any]]]) -> ControlSeries | None:
    if not statuses:
        return None
    error = np.full((len(statuses), 4), np.nan)
    target = np.zeros(len(statuses), dtype=np.int64)
    for i, (_, s) in enumerate(statuses):
        e = s.get("error")
        if isinstance(e, list) and len(e) == 4:
            error[i] = [math.nan if v is None else float(v) for v in e]
        target[i] = int(s.get("target_id", -1))
    stamps = np.array([t for t, _ in statuses], dtype=np.int64)
    return ControlSeries(stamps, error, target)


def collect(messages: Iterable[Any], source: str) -> FlightRecords:
    """The report's records among a flight's messages (several logs' messages, in any order)."""
    last_map: dict[str, Any] | None = None
    sigma: dict[int, list[tuple[int, np.ndarray]]] = {}
    detections: list[FrameMarks] = []
    video: list[int] = []
    statuses: list[tuple[int, dict[str, Any]]] = []
    handoffs: list[Handoff] = []
    summary: dict[str, Any] | None = None
    for m in messages:
        p = m.payload
        if m.topic == VIDEO_TOPIC:
            video.append(m.log_time_ns)
        elif m.topic == DETECTIONS_TOPIC and isinstance(p, dict):
            detections.append(frame_marks(p, m.log_time_ns, source))
        elif m.topic == MAP_TOPIC and isinstance(p, dict):
            # before the map is anchored at the origin marker its world is another one: leave those out
            if not p.get("anchored_at_origin", True):
                continue
            last_map = p
            for i, k in enumerate(p.get("markers", [])):
                marker = marker_from_wire(k, f"{source}: {MAP_TOPIC} markers[{i}]")
                if marker.sigma_world_m is not None:
                    sigma.setdefault(marker.marker_id, []).append((m.log_time_ns, marker.sigma_world_m))
        elif m.topic == CONTROL_STATUS_TOPIC and isinstance(p, dict):
            statuses.append((m.log_time_ns, p))
        elif m.topic == CONTROL_EVENT_TOPIC and isinstance(p, dict):
            if p.get("kind") in HANDOFF_KINDS and p.get("marker_id") is not None:
                handoffs.append(Handoff(int(p.get("stamp_ns", m.log_time_ns)), int(p["marker_id"]), str(p["kind"])))
        elif m.topic == CONTROL_SUMMARY_TOPIC and isinstance(p, dict):
            summary = p
    markers: tuple[MapMarker, ...] = ()
    if last_map is not None:
        markers = tuple(
            marker_from_wire(k, f"{source}: {MAP_TOPIC} markers[{i}]") for i, k in enumerate(last_map["markers"])
        )
    notes = []
    has_cov = any(k.position_cov_world_m2 is not None for k in markers)
    if markers and not has_cov:
        notes.append("the map's messages carry no marker covariance (all zeros): no position uncertainty")
    anchors = anchor_ids(markers)
    if anchors:
        notes.append(
            f"marker {', '.join(map(str, anchors))}: position 1-sigma about 0, the graph's anchor (the first marker "
            "seen); every marker's uncertainty is relative to it, not to the origin marker"
        )
    statuses.sort(key=lambda s: s[0])
    return FlightRecords(
        markers=tuple(sorted(markers, key=lambda k: k.marker_id)),
        map_has_covariance=has_cov,
        sigma=tuple(
            SigmaSeries(i, np.array([t for t, _ in rows], dtype=np.int64), np.array([s for _, s in rows]))
            for i, rows in sorted(sigma.items())
        ),
        detections=tuple(sorted(detections, key=lambda d: d.stamp_ns)),
        video_stamps_ns=np.array(sorted(video), dtype=np.int64),
        control=_control_series(statuses),
        handoffs=tuple(sorted(handoffs, key=lambda h: h.stamp_ns)),
        control_summary=summary,
        notes=tuple(notes),
    )


def marks_at(detections: tuple[FrameMarks, ...], stamps_ns: np.ndarray, stamp_ns: int) -> FrameMarks | None:
    """The detections of the picture of ``stamp_ns`` (``stamps_ns``: theirs, sorted), or None."""
    i = int(np.searchsorted(stamps_ns, stamp_ns))
    return detections[i] if i < len(detections) and int(stamps_ns[i]) == stamp_ns else None


def video_rate_hz(stamps_ns: np.ndarray) -> float:
    """The video's frame rate from its stamps: the median interval's (a dropped frame or a late one does not
    move it), 30 when there are fewer than two."""
    if len(stamps_ns) < 2:
        return 30.0
    step = float(np.median(np.diff(stamps_ns)))
    return NS_PER_S / step if step > 0 else 30.0


def yaw_rad(quat_xyzw: np.ndarray) -> np.ndarray:
    """(N,) heading: the angle of the body's x axis about the world's z, counter-clockwise from x (rad)."""
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = q.T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_rad(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def heading_errors_rad(ev: Evaluation, estimate: Trajectory, truth: Trajectory) -> np.ndarray:
    """(ev.matched,) the estimate's heading minus the truth's at each matched pose (rad, in (-π, π]), the
    estimate turned by the evaluation's alignment; the truth's heading interpolated (unwrapped) at the
    pose's time plus the offset."""
    at_ns = np.rint(ev.stamps_s * NS_PER_S).astype(np.int64)
    idx = np.clip(np.searchsorted(estimate.stamps_ns, at_ns), 0, len(estimate) - 1)
    # the nearest of the two neighbours (the stamps went through float seconds)
    left = np.clip(idx - 1, 0, len(estimate) - 1)
    idx = np.where(np.abs(estimate.stamps_ns[left] - at_ns) < np.abs(estimate.stamps_ns[idx] - at_ns), left, idx)
    R = ev.truth_T_estimate.R
    align_yaw = math.atan2(R[1, 0], R[0, 0])
    est_yaw = yaw_rad(estimate.quat_xyzw[idx]) + align_yaw
    origin = int(truth.stamps_ns[0])
    truth_t = (truth.stamps_ns - origin) / NS_PER_S
    truth_yaw = np.interp((at_ns - origin) / NS_PER_S + ev.offset_s, truth_t, np.unwrap(yaw_rad(truth.quat_xyzw)))
    return wrap_rad(est_yaw - truth_yaw)


def flight_span_ns(records: FlightRecords, *trajectories: Trajectory | None) -> tuple[int, int] | None:
    """(first, last) stamp of the video, else of the poses: the span the report shows."""
    if len(records.video_stamps_ns):
        return int(records.video_stamps_ns[0]), int(records.video_stamps_ns[-1])
    spans = [(int(t.stamps_ns[0]), int(t.stamps_ns[-1])) for t in trajectories if t is not None and len(t)]
    if not spans:
        return None
    return min(a for a, _ in spans), max(b for _, b in spans)


def anchor_ids(markers: tuple[MapMarker, ...]) -> tuple[int, ...]:
    """The markers whose covariance says they are certain: the graph's anchor (see ANCHOR_SIGMA_M)."""
    return tuple(
        k.marker_id for k in markers if k.sigma_world_m is not None and float(k.sigma_world_m.max()) < ANCHOR_SIGMA_M
    )


def marker_table(markers: tuple[MapMarker, ...]) -> list[dict[str, Any]]:
    """The markers as JSON-able rows: id, size, position (m), 1-sigma along world x y z (m) or None."""
    rows = []
    for k in markers:
        sigma = k.sigma_world_m
        rows.append(
            {
                "id": k.marker_id,
                "size_m": k.size_m,
                "position_m": [float(v) for v in k.world_T_marker.t],
                "sigma_m": None if sigma is None else [float(v) for v in sigma],
            }
        )
    return rows


def dumps_summary(summary: dict[str, Any]) -> str:
    return json.dumps(summary, indent=2, allow_nan=False) + "\n"


__all__ = [
    "ANCHOR_SIGMA_M",
    "CONTROL_EVENT_TOPIC",
    "CONTROL_STATUS_TOPIC",
    "DETECTIONS_TOPIC",
    "MAP_TOPIC",
    "REPORT_TOPICS",
    "VIDEO_TOPIC",
    "ControlSeries",
    "FlightRecords",
    "FrameMarks",
    "Handoff",
    "MapMarker",
    "Mark",
    "SigmaSeries",
    "anchor_ids",
    "collect",
    "flight_span_ns",
    "frame_marks",
    "heading_errors_rad",
    "marker_from_wire",
    "marker_table",
    "markers_from_course",
    "marks_at",
    "video_rate_hz",
    "wrap_rad",
    "yaw_rad",
]
