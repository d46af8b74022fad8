"""The SLAM service's messages on the wire: UTF-8 JSON objects, each with ``schema`` and ``version``.

Pure encoding and decoding; no sockets. Every message is one JSON object:

``tellonav/<drone>/pose`` — ``{"schema": "tellonav.pose", "version": 1, "drone", "stamp_ns",
"world_T_body": {"position_m": [x, y, z], "orientation_xyzw": [qx, qy, qz, qw]}, "world_T_cam": {…},
"covariance_body": [36], "covariance_cam": [36], "markers_seen": [ids], "keyframe": bool,
"reprojection_rms_px", "latency_ms"}``. Covariances: row-major 6x6, rotation (rad) then translation (m),
a right perturbation (in the body / camera frame). ``keyframe``: the frame became a keyframe; the live
service publishes a pose before the frame's map update decides that, so its poses say false.

``tellonav/<drone>/map`` — ``{"schema": "tellonav.map", "version": 1, "drone", "map_version",
"origin_id", "dictionary", "anchored_at_origin", "markers": [{"id", "size_m", "position_m",
"orientation_xyzw", "covariance": [36]}]}`` (``world_T_marker``; also answered as a queryable).

``tellonav/<drone>/detections`` — ``{"schema": "tellonav.detections", "version": 1, "drone",
"stamp_ns", "image_size": [w, h], "markers": [{"id", "size_m", "corners_px": [[x, y] x4]}],
"rejected_near_border": [ids]}``.

``tellonav/<drone>/health`` — ``{"schema": "tellonav.health", "version": 1, "drone", "stamp_ns",
"status": "ok"|"searching"|"lost"|"degraded"|"stopped", "message", "frames", "frames_localised",
"latency_ms_median", "latency_ms_p99", "video_fps", "state_age_s", "velocity_trusted",
"frames_skipped"}``. ``searching``: not localised yet; ``lost``: localised before, but no frame for the
last second was; the latencies (ms, frame receipt to pose publication) over about the last 10 s;
``velocity_trusted`` false once the estimator stopped using the Tello's velocity; ``frames_skipped``
the decoded pictures the service passed over for a newer one since it started (the last two absent in
older messages: read as true and 0).

``tellonav/<drone>/state`` — ``{"schema": "tellonav.state", "version": 1, "drone", "stamp_ns", "sdk",
"roll_rad", …}``: the Tello state in SI, its fields as :func:`tellonav.messages.state_to_dict` names
them, stamped with its receive time on the service's clock.

A reader must check ``schema`` and reject a ``version`` it does not know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from slam.types import FrameDetections, MapEstimate, MarkerEstimate, PoseEstimate
from tellonav import jsonwire
from tellonav.errors import DecodeError
from tellonav.geometry import Transform
from tellonav.jsonwire import pose_json
from tellonav.messages import TelloState, state_from_dict, state_to_dict

VERSION = 1


def _pose_from(d: Any, field: str) -> Transform:
    try:
        return Transform.from_quat_xyzw(d["orientation_xyzw"], d["position_m"])
    except (KeyError, TypeError, ValueError) as e:
        raise DecodeError(f"{field}: expected position_m and orientation_xyzw ({e})") from e


def _cov_json(c: np.ndarray) -> list[float]:
    return [float(v) if math.isfinite(v) else 0.0 for v in np.asarray(c, dtype=float).reshape(36)]


def _cov_from(v: Any, field: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.size != 36:
        raise DecodeError(f"{field}: expected 36 numbers, got {a.size}")
    return a.reshape(6, 6)


def _marker_json(marker_id: int, size_m: float, **fields: Any) -> dict[str, Any]:
    return {"id": int(marker_id), "size_m": float(size_m), **fields}


def _dump(schema: str, drone: str, fields: dict[str, Any]) -> bytes:
    """One message: ``schema``, ``version`` and ``drone`` first, then ``fields``."""
    return jsonwire.dump({"schema": schema, "version": VERSION, "drone": drone, **fields})


def _load(data: bytes, schema: str) -> dict[str, Any]:
    return jsonwire.load(data, schema, VERSION)


def encode_pose(
    drone: str,
    est: PoseEstimate,
    latency_ms: float,
    compute_ms: float | None = None,
    compute_cpu_ms: float | None = None,
) -> bytes:
    """``compute_ms`` (optional): the service's own detection + localisation of the frame, wall clock;
    ``compute_cpu_ms`` (optional): the same in the service thread's CPU time (well under ``compute_ms``:
    the frame waited, for a core or for OpenCV's worker threads)."""
    rms = est.reprojection_rms_px
    extra: dict[str, float] = {}
    if compute_ms is not None:
        extra["compute_ms"] = float(compute_ms)
    if compute_cpu_ms is not None:
        extra["compute_cpu_ms"] = float(compute_cpu_ms)
    return _dump(
        "tellonav.pose",
        drone,
        {
            "stamp_ns": int(est.stamp_ns),
            "world_T_body": pose_json(est.world_T_body),
            "world_T_cam": pose_json(est.world_T_cam),
            "covariance_body": _cov_json(est.covariance_body),
            "covariance_cam": _cov_json(est.covariance_cam),
            "markers_seen": [int(i) for i in est.markers_seen],
            "keyframe": bool(est.keyframe),
            "reprojection_rms_px": float(rms) if math.isfinite(rms) else None,
            "latency_ms": float(latency_ms),
            **extra,
        },
    )


@dataclass(frozen=True)
class PoseMessage:
    drone: str
    estimate: PoseEstimate
    latency_ms: float


def decode_pose(data: bytes) -> PoseMessage:
    o = _load(data, "tellonav.pose")
    try:
        rms = o.get("reprojection_rms_px")
        est = PoseEstimate(
            stamp_ns=int(o["stamp_ns"]),
            world_T_body=_pose_from(o["world_T_body"], "world_T_body"),
            world_T_cam=_pose_from(o["world_T_cam"], "world_T_cam"),
            covariance_body=_cov_from(o["covariance_body"], "covariance_body"),
            covariance_cam=_cov_from(o["covariance_cam"], "covariance_cam"),
            markers_seen=tuple(int(i) for i in o["markers_seen"]),
            keyframe=bool(o["keyframe"]),
            reprojection_rms_px=float("nan") if rms is None else float(rms),
        )
        return PoseMessage(str(o["drone"]), est, float(o["latency_ms"]))
    except (KeyError, TypeError, ValueError) as e:
        raise DecodeError(f"tellonav.pose: missing or bad field: {e}") from e


def encode_map(drone: str, m: MapEstimate) -> bytes:
    markers = [
        _marker_json(k.marker_id, k.size_m, **pose_json(k.world_T_marker), covariance=_cov_json(k.covariance))
        for k in m.markers
    ]
    header = {"map_version": int(m.version), "origin_id": int(m.origin_id), "dictionary": m.dictionary}
    return _dump("tellonav.map", drone, {**header, "anchored_at_origin": m.anchored_at_origin, "markers": markers})


def decode_map(data: bytes) -> MapEstimate:
    o = _load(data, "tellonav.map")
    try:
        markers = tuple(
            MarkerEstimate(
                int(k["id"]),
                float(k["size_m"]),
                _pose_from(k, f"markers[{i}]"),
                _cov_from(k["covariance"], f"markers[{i}].covariance"),
            )
            for i, k in enumerate(o["markers"])
        )
        return MapEstimate(
            int(o["origin_id"]), str(o["dictionary"]), markers, int(o["map_version"]), bool(o["anchored_at_origin"])
        )
    except (KeyError, TypeError, ValueError) as e:
        raise DecodeError(f"tellonav.map: missing or bad field: {e}") from e


def encode_detections(drone: str, frame: FrameDetections) -> bytes:
    return _dump(
        "tellonav.detections",
        drone,
        {
            "stamp_ns": int(frame.stamp_ns),
            "image_size": [int(frame.image_size[0]), int(frame.image_size[1])],
            "markers": [
                _marker_json(d.marker_id, d.size_m, corners_px=np.asarray(d.corners_px, float).reshape(4, 2).tolist())
                for d in frame.detections
            ],
            "rejected_near_border": [int(i) for i in frame.rejected_near_border],
        },
    )


def decode_detections(data: bytes) -> dict[str, Any]:
    """Detections as the checked JSON object (corners only; the PnP candidates stay in the service)."""
    return _load(data, "tellonav.detections")


@dataclass(frozen=True)
class Health:
    drone: str
    stamp_ns: int
    status: str  # ok | searching | lost | degraded | stopped
    message: str
    frames: int
    frames_localised: int
    latency_ms_median: float
    latency_ms_p99: float
    video_fps: float
    state_age_s: float | None
    velocity_trusted: bool = True
    frames_skipped: int = 0  # decoded pictures passed over for a newer one (never estimated)


def encode_health(h: Health) -> bytes:
    def fin(v: float | None) -> float | None:
        return None if v is None or not math.isfinite(v) else float(v)

    return _dump(
        "tellonav.health",
        h.drone,
        {
            "stamp_ns": int(h.stamp_ns),
            "status": h.status,
            "message": h.message,
            "frames": h.frames,
            "frames_localised": h.frames_localised,
            "latency_ms_median": fin(h.latency_ms_median),
            "latency_ms_p99": fin(h.latency_ms_p99),
            "video_fps": fin(h.video_fps),
            "state_age_s": fin(h.state_age_s),
            "velocity_trusted": bool(h.velocity_trusted),
            "frames_skipped": int(h.frames_skipped),
        },
    )


def decode_health(data: bytes) -> Health:
    o = _load(data, "tellonav.health")
    try:
        nan = float("nan")
        return Health(
            str(o["drone"]),
            int(o["stamp_ns"]),
            str(o["status"]),
            str(o["message"]),
            int(o["frames"]),
            int(o["frames_localised"]),
            nan if o["latency_ms_median"] is None else float(o["latency_ms_median"]),
            nan if o["latency_ms_p99"] is None else float(o["latency_ms_p99"]),
            nan if o["video_fps"] is None else float(o["video_fps"]),
            None if o["state_age_s"] is None else float(o["state_age_s"]),
            bool(o.get("velocity_trusted", True)),
            int(o.get("frames_skipped", 0)),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise DecodeError(f"tellonav.health: missing or bad field: {e}") from e


def encode_state(drone: str, state: TelloState) -> bytes:
    return _dump("tellonav.state", drone, state_to_dict(state))


@dataclass(frozen=True)
class StateMessage:
    drone: str
    state: TelloState


def decode_state(data: bytes) -> StateMessage:
    o = _load(data, "tellonav.state")
    return StateMessage(str(o.get("drone", "")), state_from_dict(o))
