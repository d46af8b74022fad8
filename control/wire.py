"""The controller's messages on zenoh and in its flight log: UTF-8 JSON with ``schema`` and ``version``.

``tellonav/<drone>/control`` — ``{"schema": "tellonav.control", "version": 1, "drone", "stamp_ns", "phase",
"autonomy", "mode", "target_id", "error": [x_m, y_m, z_m, yaw_deg] | null, "sticks": [lr, fb, ud, yaw],
"pose_age_s", "latency_s", "battery_frac", "height_m", "failsafe", "world_T_body": {position_m,
orientation_xyzw} | null, "visited": [ids]}``, once per control step. The error is the thesis's: target
minus the marker in the camera frame for x, y, z; measured minus target yaw (see control/alignment.py).

``tellonav/<drone>/control/event`` — ``{"schema": "tellonav.control_event", "version": 1, "drone",
"stamp_ns", "kind", "message", "marker_id"}``: hand-offs, failsafes, commands.

``stamp_ns``: the controller's monotonic clock. A reader must reject a version it does not know.
"""

from __future__ import annotations

from typing import Any

from control.controller import ControlStatus
from control.events import ControlEvent
from tellonav import jsonwire
from tellonav.jsonwire import dump, finite, pose_json

VERSION = 1
__all__ = ["VERSION", "dump", "error_dict", "event_dict", "load", "status_dict"]


def _message(schema: str, drone: str, stamp_ns: int, **fields: Any) -> dict[str, Any]:
    """A message of ``schema``: its schema, version, drone and stamp first, then ``fields``."""
    return {"schema": schema, "version": VERSION, "drone": drone, "stamp_ns": int(stamp_ns), **fields}


def status_dict(drone: str, s: ControlStatus) -> dict[str, Any]:
    return _message(
        "tellonav.control",
        drone,
        s.stamp_ns,
        phase=s.phase.value,
        autonomy=bool(s.autonomy),
        mode=s.mode,
        target_id=int(s.target_id),
        error=None if s.error is None else [float(v) for v in s.error],
        sticks=s.sticks.as_list(),
        pose_age_s=finite(s.pose_age_s),
        latency_s=finite(s.latency_s),
        battery_frac=finite(s.battery_frac),
        height_m=finite(s.height_m),
        failsafe=s.failsafe,
        world_T_body=None if s.world_T_body is None else pose_json(s.world_T_body),
        visited=[int(i) for i in s.visited],
    )


def error_dict(s: ControlStatus) -> dict[str, Any] | None:
    """The error alone, for the flight log's ``/control/error`` (``tellonav.ControlError``, with a JSON
    schema so Foxglove's Plot panel offers its fields); None while there is no target to err from."""
    if s.error is None:
        return None
    x, y, z, yaw = (float(v) for v in s.error)
    return {"stamp_ns": int(s.stamp_ns), "target_id": int(s.target_id), "x_m": x, "y_m": y, "z_m": z,
            "yaw_deg": yaw, "mode": s.mode}  # fmt: skip


def event_dict(drone: str, e: ControlEvent) -> dict[str, Any]:
    return _message("tellonav.control_event", drone, e.stamp_ns, kind=e.kind.value, message=e.message,
                    marker_id=e.marker_id)


def load(data: bytes, schema: str) -> dict[str, Any]:
    """The checked JSON object of a ``tellonav.control`` or ``tellonav.control_event`` message."""
    return jsonwire.load(data, schema, VERSION)
