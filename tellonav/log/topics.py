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
TF = "/tf"  # foxglove.FrameTransform world -> body (so Foxglove's 3D panel shows the drone)

STATE_SCHEMA_NAME = "tellonav.TelloState"
STATE_RAW_SCHEMA_NAME = "tellonav.RawState"
COMMAND_SCHEMA_NAME = "tellonav.CommandRecord"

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
