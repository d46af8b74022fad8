"""Topic and schema names of the flight log, and the JSON schemas of its JSON channels.

Shared by the writer and the reader so both agree on one spelling.
"""

from __future__ import annotations

from typing import Any

VIDEO = "/tello/video"  # foxglove.CompressedVideo, h264 Annex-B, frame_id "cam"
STATE = "/tello/state"  # JSON TelloState (SI, forward-left-up)
STATE_RAW = "/tello/state_raw"  # JSON {"text": ...}: the packet as it arrived, also unparsable ones
COMMANDS = "/tello/commands"  # JSON CommandRecord
GROUND_TRUTH = "/sim/ground_truth"  # foxglove.PoseInFrame, frame_id "world", pose = world_T_body
TF = "/tf"  # foxglove.FrameTransform: world -> body, body -> cam, world -> marker<id> (Foxglove's 3D panel)
CAMERA_CALIBRATION = "/tello/calibration"  # foxglove.CameraCalibration, frame_id "cam" (the video's)
LOG = "/log"  # foxglove.Log: the program's own log lines
SLAM_MARKERS = "/slam/markers"  # foxglove.SceneUpdate: each mapped marker's plate and id, in marker<id>
SLAM_TRAJECTORY = "/slam/trajectory"  # foxglove.PosesInFrame: world_T_body so far, decimated
CONTROL_TARGET = "/control/target"  # foxglove.PoseInFrame: world_T_marker of the controller's target
CONTROL_ERROR = "/control/error"  # JSON tellonav.ControlError: the controller's error to its target

STATE_SCHEMA_NAME = "tellonav.TelloState"
STATE_RAW_SCHEMA_NAME = "tellonav.RawState"
COMMAND_SCHEMA_NAME = "tellonav.CommandRecord"
CONTROL_ERROR_SCHEMA_NAME = "tellonav.ControlError"

RUN_METADATA_NAME = "tellonav.run"  # metadata record: course, camera, seed, command line

_NUMBER = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3}
_VEC3_OR_NULL = {"anyOf": [_VEC3, {"type": "null"}]}

STATE_JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": STATE_SCHEMA_NAME,
    "description": "Tello state packet in SI units, forward-left-up (see tellonav.messages.TelloState).",
    "type": "object",
    "properties": {
        "stamp_ns": {"type": "integer", "description": "receive time, ns"},
        "sdk": {"type": "string"},
        "roll_rad": _NUMBER,
        "pitch_rad": {"type": "number", "description": "positive: nose down"},
        "yaw_rad": {"type": "number", "description": "positive: counter-clockwise seen from above"},
        "velocity_mps": _VEC3,
        "accel_mps2": _VEC3,
        "tof_m": _NUMBER,
        "height_m": _NUMBER,
        "baro_m": _NUMBER,
        "battery_frac": _NUMBER,
        "flight_time_s": _NUMBER,
        "temp_low_c": _NUMBER,
        "temp_high_c": _NUMBER,
        "mission_pad_id": {"type": "integer"},
        "mission_pad_position_m": _VEC3_OR_NULL,
        "mission_pad_rpy_rad": _VEC3_OR_NULL,
    },
    "required": ["stamp_ns", "sdk", "roll_rad", "pitch_rad", "yaw_rad", "velocity_mps", "accel_mps2"],
}

STATE_RAW_JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": STATE_RAW_SCHEMA_NAME,
    "description": "A state packet exactly as it arrived; bytes mapped 1:1 to code points (latin-1).",
    "type": "object",
    "properties": {
        "text": {"type": "string"},
        "parsed": {"type": "boolean", "description": "whether the driver could parse it"},
    },
    "required": ["text", "parsed"],
}

COMMAND_JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": COMMAND_SCHEMA_NAME,
    "description": "One command exchange; times on the driver's monotonic clock, ns.",
    "type": "object",
    "properties": {
        "command": {"type": "string"},
        "sent_ns": {"type": "integer"},
        "reply": {"type": ["string", "null"]},
        "reply_ns": {"type": ["integer", "null"]},
        "outcome": {"type": "string", "enum": ["ok", "rejected", "timeout", "sent"]},
        "attempt": {"type": "integer"},
    },
    "required": ["command", "sent_ns", "reply", "reply_ns", "outcome", "attempt"],
}

CONTROL_ERROR_JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": CONTROL_ERROR_SCHEMA_NAME,
    "description": "The thesis's error to the target marker (control/alignment.py): target minus the marker "
    "in the camera frame for x, y, z; measured minus target yaw. Stamp: the controller's monotonic clock.",
    "type": "object",
    "properties": {
        "stamp_ns": {"type": "integer"},
        "target_id": {"type": "integer"},
        "x_m": _NUMBER,
        "y_m": _NUMBER,
        "z_m": _NUMBER,
        "yaw_deg": _NUMBER,
        "mode": {"type": "string", "description": "what the sticks do: track, search, hover, ..."},
    },
    "required": ["stamp_ns", "target_id", "x_m", "y_m", "z_m", "yaw_deg", "mode"],
}
