"""The Tello SDK 1.3/2.0 text protocol: reply classification, read-reply parsing, command formatting.

Pure: no I/O, no clock. Everything at this API is SI (metres, radians, m/s, fractions 0..1); the
Tello's centimetres, decimetres, degrees and percent are converted here.

Reply units of a real Tello (measured, not all in the SDK document): ``height?`` -> ``15dm``,
``tof?`` -> ``801mm``, ``time?`` -> ``11s``, ``temp?`` -> ``58~62C``, ``speed?`` -> ``100.0`` (cm/s),
``battery?`` -> ``87`` (percent), ``baro?`` -> ``147.94`` (metres), ``sdk?`` -> ``20`` (SDK 1.3 answers
``unknown command: sdk?``). A number without a unit takes the query's documented unit.

Sign conventions: body x forward, y left, z up. A positive rotation angle is counter-clockwise seen
from above (``ccw``); the Tello's ``cw``/``ccw`` take unsigned degrees.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import StrEnum

from tellonav.errors import ReplyParseError

# SDK ranges (SDK 1.3 / 2.0 documents).
MOVE_CM_MIN, MOVE_CM_MAX = 20, 500
ROTATE_DEG_MIN, ROTATE_DEG_MAX = 1, 360
SPEED_CMPS_MIN, SPEED_CMPS_MAX = 10, 100
GO_CM_MIN, GO_CM_MAX = -500, 500
GO_CM_DEADBAND = 20  # go/curve: x, y and z may not all lie inside -20..20 at once
CURVE_SPEED_CMPS_MIN, CURVE_SPEED_CMPS_MAX = 10, 60
RC_MAX = 100

MOVE_DIRECTIONS = ("up", "down", "left", "right", "forward", "back")
FLIP_DIRECTIONS = ("l", "r", "f", "b")


class ReplyKind(StrEnum):
    OK = "ok"  # the literal ``ok``
    ERROR = "error"  # ``error...``, ``out of range``, ``unknown command: ...``
    VALUE = "value"  # anything else: the answer to a read command


_ERROR_PREFIXES = ("error", "out of range", "unknown command", "unknow command")


def classify_reply(reply: str) -> ReplyKind:
    """Classify one reply text from port 8889 (whitespace and case are ignored)."""
    text = reply.strip().lower()
    if text == "ok":
        return ReplyKind.OK
    if text.startswith(_ERROR_PREFIXES):
        return ReplyKind.ERROR
    return ReplyKind.VALUE


def is_query(command: str) -> bool:
    """A read command (``battery?``, ``sdk?``...): the Tello answers with a value, never ``ok``."""
    return command.strip().endswith("?")


# Commands whose repetition has the same effect as sending them once: entering SDK mode, video on/off,
# settings, and every read. Movements are never here: repeating ``forward 50`` flies another 0.5 m.
_REPEAT_SAFE_WORDS = frozenset({"command", "streamon", "streamoff", "speed", "mon", "moff", "mdirection"})


def is_repeat_safe(command: str) -> bool:
    """True when resending ``command`` after a lost reply cannot move the drone further."""
    text = command.strip()
    if not text:
        return False
    if is_query(text):
        return True
    return text.split()[0].lower() in _REPEAT_SAFE_WORDS


_VALUE_RE = re.compile(r"^\s*(-?\d+(?:\.\d*)?)\s*([a-zA-Z%]*)\s*$")
_RANGE_RE = re.compile(r"^\s*(-?\d+(?:\.\d*)?)\s*~\s*(-?\d+(?:\.\d*)?)\s*([a-zA-Z%]*)\s*$")
_KV_RE = re.compile(r"^\s*([a-z]+\s*:\s*-?\d+(?:\.\d*)?\s*;?\s*)+$", re.IGNORECASE)


def looks_like_value(reply: str) -> bool:
    """True for the answer shape of a read command (``87``, ``15dm``, ``58~62C``, ``pitch:0;roll:0;``)."""
    return bool(_VALUE_RE.match(reply) or _RANGE_RE.match(reply) or _KV_RE.match(reply))


# The shape of each read's answer on a real Tello (units as measured: 15dm, 801mm, 11s, 58~62C,
# 100.0, 87). The protocol has no sequence numbers, so a stale duplicate of one read's answer can
# only be told from the next read's answer by its shape.
_QUERY_SHAPES: dict[str, re.Pattern[str]] = {
    "battery?": re.compile(r"^\s*\d{1,3}\s*$"),
    "height?": re.compile(r"^\s*-?\d+(\.\d*)?\s*(dm|cm|mm|m)\s*$"),
    "tof?": re.compile(r"^\s*-?\d+(\.\d*)?\s*(mm|cm|dm|m)\s*$"),
    "time?": re.compile(r"^\s*\d+(\.\d*)?\s*s\s*$"),
    "temp?": _RANGE_RE,
    "speed?": re.compile(r"^\s*\d+\.\d*\s*$"),
    "attitude?": re.compile(r"^\s*pitch\s*:", re.IGNORECASE),
    "acceleration?": re.compile(r"^\s*agx\s*:", re.IGNORECASE),
}


def reply_plausible(command: str, reply: str) -> bool:
    """Whether ``reply`` can be the answer to ``command`` (used to discard stale replies).

    A read never answers ``ok`` and, where the Tello's answer has a known shape (``_QUERY_SHAPES``),
    must have that shape; a control command never answers with a bare value. An error reply is
    plausible for either. Serial numbers and ``sdk?`` answers are free text, so those reads accept any
    non-``ok`` text.
    """
    kind = classify_reply(reply)
    if kind is ReplyKind.ERROR:
        return True
    if is_query(command):
        shape = _QUERY_SHAPES.get(command.strip().lower())
        if shape is not None:
            return bool(shape.match(reply))
        return kind is not ReplyKind.OK
    return not looks_like_value(reply)


@dataclass(frozen=True)
class Quantity:
    """A number with the unit the Tello wrote after it ('' if none); ``high`` differs for ranges."""

    low: float
    high: float
    unit: str


def parse_quantity(reply: str) -> Quantity:
    """Parse ``15dm``, ``11s``, ``801mm``, ``100.0``, ``87``, ``58~62C``; raises ReplyParseError."""
    m = _RANGE_RE.match(reply)
    if m:
        return Quantity(float(m.group(1)), float(m.group(2)), m.group(3).lower())
    m = _VALUE_RE.match(reply)
    if m:
        v = float(m.group(1))
        return Quantity(v, v, m.group(2).lower())
    raise ReplyParseError(f"not a number with a unit: {reply!r}")


_LENGTH_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}


def parse_length_m(reply: str, default_unit: str) -> float:
    """A length reply in metres; ``default_unit`` (mm/cm/dm/m) applies when the reply has none."""
    q = parse_quantity(reply)
    unit = q.unit or default_unit
    if unit not in _LENGTH_M or q.low != q.high:
        raise ReplyParseError(f"not a length: {reply!r}")
    return q.low * _LENGTH_M[unit]


def parse_height_m(reply: str) -> float:
    """``height?`` -> metres (a real Tello answers in dm: ``15dm`` -> 1.5)."""
    return parse_length_m(reply, "dm")


def parse_tof_m(reply: str) -> float:
    """``tof?`` -> metres (``801mm`` -> 0.801; a bare number is taken as mm)."""
    return parse_length_m(reply, "mm")


def parse_baro_m(reply: str) -> float:
    """``baro?`` -> metres (real values such as 147.94 are metres)."""
    return parse_length_m(reply, "m")


def parse_duration_s(reply: str) -> float:
    """``time?`` -> seconds (``11s``)."""
    q = parse_quantity(reply)
    if q.unit not in ("", "s") or q.low != q.high:
        raise ReplyParseError(f"not a duration: {reply!r}")
    return q.low


def parse_speed_mps(reply: str) -> float:
    """``speed?`` -> m/s (the Tello answers cm/s: ``100.0`` -> 1.0)."""
    q = parse_quantity(reply)
    if q.unit not in ("", "cm/s") or q.low != q.high:
        raise ReplyParseError(f"not a speed: {reply!r}")
    return q.low / 100.0


def parse_fraction(reply: str) -> float:
    """``battery?`` -> fraction 0..1 (``87`` -> 0.87)."""
    q = parse_quantity(reply)
    if q.unit not in ("", "%") or q.low != q.high or not 0.0 <= q.low <= 100.0:
        raise ReplyParseError(f"not a percentage: {reply!r}")
    return q.low / 100.0


def parse_temperature_c(reply: str) -> tuple[float, float]:
    """``temp?`` -> (low, high) degrees Celsius (``58~62C`` -> (58, 62); ``60C`` -> (60, 60))."""
    q = parse_quantity(reply)
    if q.unit not in ("", "c"):
        raise ReplyParseError(f"not a temperature: {reply!r}")
    return q.low, q.high


def parse_int(reply: str) -> int:
    """A plain integer reply (``wifi?`` -> ``90``)."""
    q = parse_quantity(reply)
    if q.unit or q.low != int(q.low):
        raise ReplyParseError(f"not an integer: {reply!r}")
    return int(q.low)


def parse_key_values(reply: str) -> dict[str, float]:
    """``pitch:0;roll:-1;yaw:3;`` -> {'pitch': 0.0, ...}; raises ReplyParseError."""
    out: dict[str, float] = {}
    for part in reply.strip().strip(";").split(";"):
        key, sep, value = part.partition(":")
        try:
            if not sep:
                raise ValueError(part)
            out[key.strip().lower()] = float(value)
        except ValueError:
            raise ReplyParseError(f"not key:value pairs: {reply!r}") from None
    return out


def parse_attitude_rad(reply: str) -> tuple[float, float, float]:
    """``attitude?`` (Tello degrees, forward-right-down) -> (roll, pitch, yaw) radians, forward-left-up."""
    kv = parse_key_values(reply)
    try:
        return math.radians(kv["roll"]), -math.radians(kv["pitch"]), -math.radians(kv["yaw"])
    except KeyError as e:
        raise ReplyParseError(f"attitude reply lacks {e}: {reply!r}") from None


def parse_acceleration_mps2(reply: str) -> tuple[float, float, float]:
    """``acceleration?`` (mg, forward-right-down) -> m/s², forward-left-up (at rest z ≈ +9.81)."""
    kv = parse_key_values(reply)
    g = 9.80665e-3
    try:
        return kv["agx"] * g, -kv["agy"] * g, -kv["agz"] * g
    except KeyError as e:
        raise ReplyParseError(f"acceleration reply lacks {e}: {reply!r}") from None


def parse_sdk_version(reply: str) -> str:
    """``sdk?`` -> ``"2.0"`` for ``20``, ``"3.0"`` for ``30``; free text is returned stripped."""
    text = reply.strip()
    if text.isdigit() and len(text) == 2:
        return f"{text[0]}.{text[1]}"
    return text


# ---------------------------------------------------------------- command formatting (SI in, text out)


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")


def _cm(name: str, value_m: float, lo: int, hi: int) -> int:
    _check_finite(name, value_m)
    cm = round(value_m * 100.0)
    if not lo <= cm <= hi:
        raise ValueError(f"{name} {value_m:.3f} m is {cm} cm, outside the SDK range {lo}..{hi} cm")
    return cm


def format_move(direction: str, distance_m: float) -> str:
    """``up|down|left|right|forward|back`` by ``distance_m`` (0.20..5.00 m) -> ``forward 50``."""
    if direction not in MOVE_DIRECTIONS:
        raise ValueError(f"direction must be one of {MOVE_DIRECTIONS}, got {direction!r}")
    return f"{direction} {_cm('distance', distance_m, MOVE_CM_MIN, MOVE_CM_MAX)}"


def _deg(angle_rad: float) -> int:
    _check_finite("angle", angle_rad)
    deg = round(math.degrees(angle_rad))
    if not ROTATE_DEG_MIN <= deg <= ROTATE_DEG_MAX:
        raise ValueError(
            f"angle {angle_rad:.4f} rad is {deg} deg, outside the SDK range {ROTATE_DEG_MIN}..{ROTATE_DEG_MAX} deg"
        )
    return deg


def format_cw(angle_rad: float) -> str:
    """Rotate clockwise (seen from above) by ``angle_rad`` > 0 -> ``cw 90``."""
    return f"cw {_deg(angle_rad)}"


def format_ccw(angle_rad: float) -> str:
    """Rotate counter-clockwise (positive yaw in forward-left-up) by ``angle_rad`` > 0 -> ``ccw 90``."""
    return f"ccw {_deg(angle_rad)}"


def format_rotate(angle_rad: float) -> str:
    """Signed yaw change, positive counter-clockwise (forward-left-up convention): ``ccw``/``cw``."""
    _check_finite("angle", angle_rad)
    return format_ccw(angle_rad) if angle_rad >= 0 else format_cw(-angle_rad)


def _speed_cmps(speed_mps: float, lo: int, hi: int) -> int:
    _check_finite("speed", speed_mps)
    cmps = round(speed_mps * 100.0)
    if not lo <= cmps <= hi:
        raise ValueError(f"speed {speed_mps:.3f} m/s is {cmps} cm/s, outside the SDK range {lo}..{hi} cm/s")
    return cmps


def format_speed(speed_mps: float) -> str:
    """Set the movement speed, 0.10..1.00 m/s -> ``speed 50``."""
    return f"speed {_speed_cmps(speed_mps, SPEED_CMPS_MIN, SPEED_CMPS_MAX)}"


def _xyz_cm(name: str, xyz_m: tuple[float, float, float]) -> tuple[int, int, int]:
    out = tuple(_cm(f"{name}.{axis}", v, GO_CM_MIN, GO_CM_MAX) for axis, v in zip("xyz", xyz_m, strict=True))
    if all(-GO_CM_DEADBAND <= c <= GO_CM_DEADBAND for c in out):
        raise ValueError(f"{name} {xyz_m} m: x, y and z may not all lie within ±0.20 m (SDK rule)")
    return out  # type: ignore[return-value]


def format_go(x_m: float, y_m: float, z_m: float, speed_mps: float) -> str:
    """Fly to (x, y, z) metres relative to the drone, passed in the SDK's ``go`` axes
    (documented x forward, y left, z up), at 0.10..1.00 m/s -> ``go 100 0 50 50``."""
    x, y, z = _xyz_cm("go", (x_m, y_m, z_m))
    return f"go {x} {y} {z} {_speed_cmps(speed_mps, SPEED_CMPS_MIN, SPEED_CMPS_MAX)}"


def format_curve(p1_m: tuple[float, float, float], p2_m: tuple[float, float, float], speed_mps: float) -> str:
    """Fly an arc through ``p1_m`` to ``p2_m`` (``go`` axes) at 0.10..0.60 m/s. The SDK's arc-radius
    limit (0.5..10 m) is checked by the drone, which answers ``error`` when it is violated."""
    a = _xyz_cm("curve p1", p1_m)
    b = _xyz_cm("curve p2", p2_m)
    s = _speed_cmps(speed_mps, CURVE_SPEED_CMPS_MIN, CURVE_SPEED_CMPS_MAX)
    return f"curve {a[0]} {a[1]} {a[2]} {b[0]} {b[1]} {b[2]} {s}"


def format_flip(direction: str) -> str:
    """``l|r|f|b`` -> ``flip f``."""
    if direction not in FLIP_DIRECTIONS:
        raise ValueError(f"flip direction must be one of {FLIP_DIRECTIONS}, got {direction!r}")
    return f"flip {direction}"


def rc_value(fraction: float) -> int:
    """A stick fraction -1..1 -> the rc integer, clamped to ±100. Non-finite input raises ValueError."""
    _check_finite("rc fraction", fraction)
    return max(-RC_MAX, min(RC_MAX, round(fraction * RC_MAX)))


def format_rc(lr: float, fb: float, ud: float, yaw: float) -> str:
    """``rc a b c d`` from stick fractions in the Tello's own rc sense: ``lr`` + right, ``fb`` + forward,
    ``ud`` + up, ``yaw`` + clockwise (seen from above). Each is clamped to -1..1 (±100)."""
    return f"rc {rc_value(lr)} {rc_value(fb)} {rc_value(ud)} {rc_value(yaw)}"


RC_NEUTRAL = "rc 0 0 0 0"
