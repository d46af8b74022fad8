"""Messages that cross thread, process and file boundaries. Frozen dataclasses, SI units.

Sign conventions (the driver converts to these from the Tello's own):
- The Tello reports attitude and velocity in a forward-right-down sense (roll right-wing-down +,
  pitch nose-up +, yaw clockwise +, z down). Here everything is forward-left-up (body x forward,
  y left, z up; world z up): ``roll_rad = roll``, ``pitch_rad = -pitch``, ``yaw_rad = -yaw`` and
  ``velocity_mps = (vgx, -vgy, -vgz) / 10`` (the Tello's are dm/s), ``accel_mps2 = (agx, -agy, -agz) *
  g / 1000`` (mg), so a drone at rest reads ``accel_mps2[2] ≈ +9.81``.
- ``pitch_rad`` positive means nose down (a rotation about body +y, which points left).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from tellonav.geometry import Transform


@dataclass(frozen=True)
class TelloState:
    """One state packet from port 8890, converted to SI and forward-left-up. ``stamp_ns``: receive time."""

    stamp_ns: int
    sdk: str  # "1.3" or "2.0" (2.0 carries the mission-pad fields)
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    velocity_mps: tuple[float, float, float]
    accel_mps2: tuple[float, float, float]
    tof_m: float  # time-of-flight distance to the floor below; a real Tello reads 0.1 on the ground
    height_m: float  # height above the take-off point
    baro_m: float
    battery_frac: float  # 0..1
    flight_time_s: float  # seconds the motors have run
    temp_low_c: float
    temp_high_c: float
    mission_pad_id: int = -1  # -1 / -2: none detected or detection off
    mission_pad_position_m: tuple[float, float, float] | None = None
    mission_pad_rpy_rad: tuple[float, float, float] | None = None


class CommandOutcome(StrEnum):
    OK = "ok"  # the drone said ok, or answered a read command with a value
    REJECTED = "rejected"  # error / out of range / unknown command
    TIMEOUT = "timeout"
    NO_REPLY_EXPECTED = "sent"  # rc: the Tello never answers


@dataclass(frozen=True)
class CommandRecord:
    """One command exchange as it happened. Times are the driver's monotonic clock, nanoseconds."""

    command: str
    sent_ns: int
    reply: str | None
    reply_ns: int | None
    outcome: CommandOutcome
    attempt: int = 1  # >1 only for commands that are safe to repeat


@dataclass(frozen=True, eq=False)
class VideoFrame:
    """A decoded picture. ``image`` is BGR uint8 (H, W, 3); ``stamp_ns``: when its last byte arrived."""

    stamp_ns: int
    index: int  # decoded picture counter since the stream started
    image: np.ndarray


@dataclass(frozen=True)
class AccessUnit:
    """One H.264 access unit in Annex-B form (SPS/PPS prepended before a keyframe)."""

    stamp_ns: int
    data: bytes
    keyframe: bool


@dataclass(frozen=True)
class GroundTruth:
    """The simulator's true ``world_T_body``; for evaluation and logs, never for the estimator."""

    stamp_ns: int
    world_T_body: Transform


class LinkObserver:
    """Receives everything that crosses the drone link, as it happens (the flight log is one).

    Called from the driver's threads: implementations must be thread-safe and quick. The default
    methods do nothing, so an observer overrides only what it records.
    """

    def on_command(self, record: CommandRecord) -> None:  # one finished exchange
        pass

    def on_state(self, stamp_ns: int, raw: bytes, state: TelloState | None) -> None:  # None: unparsable
        pass

    def on_access_unit(self, unit: AccessUnit) -> None:  # reassembled H.264, before decoding
        pass

    def on_ground_truth(self, truth: GroundTruth) -> None:  # simulator only
        pass
