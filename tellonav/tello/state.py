"""Tello state packets (UDP port 8890): a pure parser and a receiving thread.

SDK 1.3 packet (ASCII, ``;``-terminated pairs, usually followed by ``\\r\\n``)::

    pitch:3;roll:-1;yaw:0;vgx:0;vgy:0;vgz:0;templ:50;temph:54;tof:10;h:0;bat:51;baro:147.94;time:0;
    agx:54.00;agy:28.00;agz:-1004.00;

SDK 2.0 prefixes the mission-pad fields ``mid:-1;x:0;y:0;z:0;mpry:0,0,0;``.

Conversions (exactly those of ``tellonav.messages``' docstring; forward-left-up, SI): attitude degrees ->
radians with ``roll = roll``, ``pitch = -pitch``, ``yaw = -yaw``; ``velocity = (vgx, -vgy, -vgz) / 10`` m/s
(dm/s); ``accel = (agx, -agy, -agz) * g / 1000`` m/s² (mg); ``tof`` and ``h`` cm -> m; ``bat`` percent ->
fraction; ``time`` seconds; ``templ``/``temph`` °C. ``baro`` is taken as metres: the SDK document says
cm, but real packets read e.g. ``147.94``, which is plainly a pressure altitude in metres. Mission pad
(SDK 2.0, only when ``mid`` >= 1): ``x, y, z`` cm -> m in the pad's axes; ``mpry`` is pitch,roll,yaw in
degrees, returned as (roll, pitch, yaw) radians with the same sign flips as the attitude.

Hostile input: the state port takes packets from anyone who can send with the drone's address, so
``parse_state`` trusts nothing and raises only StateParseError. Every value must be a plain ASCII number
(``-?digits[.digits]``: no ``inf``, ``nan``, exponents or underscores, which ``float()`` would read) and
lie within what a Tello can report, in its own units (constants of ``tellonav.tello.protocol``, shared
with the reply parsers):

======================  ===================  ==============================================================
field                   accepted             why
======================  ===================  ==============================================================
pitch roll yaw, mpry    ±180 deg             the range of an Euler angle
vgx vgy vgz             ±500 dm/s            50 m/s: six times the top speed, room for a fall or a throw
tof h                   ±10000 cm            the ToF reads 6553 when it sees nothing; nothing is farther
bat                     0..100 %             a percentage
templ temph             -50..150 °C          beyond what the electronics survive
baro                    ±20000 m             any pressure altitude on Earth, with room for a bad reference
time                    0..1e6 s             motor time; a battery lasts less than an hour
agx agy agz             ±16000 mg            the IMU's largest full-scale range, ±16 g
mid                     integer -2..8        -2 detection off, -1 no pad, 1..8 the pads
x y z                   ±500 cm              pads are seen from a few metres at most; -100/-200 sentinels
======================  ===================  ==============================================================

A value outside its range rejects the whole packet (``BAD_VALUE``): a packet with one absurd field is
not a reading to trust for the others. ``StateReceiver`` counts every rejected packet under its reason
and goes on; nothing a sender can put in a datagram stops it.
"""

from __future__ import annotations

import logging
import math
import operator
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

from tellonav.errors import DecodeError, WorkerFailed
from tellonav.messages import LinkObserver, TelloState
from tellonav.tello.protocol import (
    ACCEL_MG_MAX,
    ATTITUDE_DEG_MAX,
    BARO_M_MAX,
    BATTERY_PCT_MAX,
    BATTERY_PCT_MIN,
    DISTANCE_CM_MAX,
    MOTOR_TIME_S_MAX,
    PAD_CM_MAX,
    PAD_ID_MAX,
    PAD_ID_MIN,
    TEMP_C_MAX,
    TEMP_C_MIN,
    VELOCITY_DMPS_MAX,
)
from tellonav.tello.udp import bind_udp, datagrams, wait_newer

log = logging.getLogger(__name__)

_G_PER_MG = 9.80665 / 1000.0
_REQUIRED = (
    "pitch", "roll", "yaw", "vgx", "vgy", "vgz", "templ", "temph", "tof", "h", "bat", "baro", "time",
    "agx", "agy", "agz",
)  # fmt: skip
_MISSION = ("mid", "x", "y", "z", "mpry")
# (low, high) of each of _REQUIRED, in the Tello's units (the module docstring gives the reasons).
_RANGES: tuple[tuple[float, float], ...] = (
    *[(-ATTITUDE_DEG_MAX, ATTITUDE_DEG_MAX)] * 3,
    *[(-VELOCITY_DMPS_MAX, VELOCITY_DMPS_MAX)] * 3,
    *[(TEMP_C_MIN, TEMP_C_MAX)] * 2,
    *[(-DISTANCE_CM_MAX, DISTANCE_CM_MAX)] * 2,
    (BATTERY_PCT_MIN, BATTERY_PCT_MAX),
    (-BARO_M_MAX, BARO_M_MAX),
    (0.0, MOTOR_TIME_S_MAX),
    *[(-ACCEL_MG_MAX, ACCEL_MG_MAX)] * 3,
)
# The same for the SDK 2.0 fields mid, x, y, z and mpry's three angles.
_MISSION_RANGES: tuple[tuple[float, float], ...] = (
    (PAD_ID_MIN, PAD_ID_MAX),
    *[(-PAD_CM_MAX, PAD_CM_MAX)] * 3,
    *[(-ATTITUDE_DEG_MAX, ATTITUDE_DEG_MAX)] * 3,
)
_MISSION_NAMES = ("mid", "x", "y", "z", "mpry pitch", "mpry roll", "mpry yaw")
_BOUNDS = {r: (tuple(lo for lo, _ in r), tuple(hi for _, hi in r)) for r in (_RANGES, _MISSION_RANGES)}
_NUM = rb"(-?\d+(?:\.\d+)?)"
_NUM_TEXT = re.compile(r"\s*+-?\d++(?:\.\d*+)?+\s*+", re.ASCII)
_FAST_13 = re.compile(b"".join(k.encode() + b":" + _NUM + b";" for k in _REQUIRED))
_FAST_20 = re.compile(
    b"mid:"
    + _NUM
    + b";x:"
    + _NUM
    + b";y:"
    + _NUM
    + b";z:"
    + _NUM
    + b";mpry:"
    + b",".join([_NUM] * 3)
    + b";"
    + _FAST_13.pattern
)


class StateRejectReason(StrEnum):
    EMPTY = "empty"
    BINARY = "binary"  # not ASCII, e.g. the 0xCC-framed binary packets some firmwares send
    TRUNCATED = "truncated"  # does not end with a complete ``key:value;`` pair
    MALFORMED = "malformed"  # a part without ``key:value`` shape, or a duplicated key
    MISSING_FIELD = "missing_field"
    BAD_VALUE = "bad_value"  # a value that is not a plain finite number, or out of its range
    UNEXPECTED = "unexpected"  # the receiver met an exception other than StateParseError (a bug): logged


class StateParseError(DecodeError):
    """A state packet could not be parsed; ``reason`` says why (a StateRejectReason)."""

    def __init__(self, reason: StateRejectReason, detail: str) -> None:
        super().__init__(f"state packet rejected ({reason}): {detail}")
        self.reason = reason


def _float(fields: dict[str, str], key: str) -> float:
    return _num(key, fields[key])


def _clip(text: str | bytes) -> str:
    """Text quoted for an error message: one line, at most about 32 characters."""
    return repr(text) if len(text) <= 32 else f"{text[:32]!r}... ({len(text)} long)"


def _num(key: str, text: str) -> float:
    # float() alone would take "inf", "nan", "1e400" and "1_0"; only plain decimals are a Tello's.
    if not _NUM_TEXT.fullmatch(text):
        raise StateParseError(StateRejectReason.BAD_VALUE, f"{key}:{_clip(text)}")
    return float(text)  # a long run of digits is infinite here; _check_ranges refuses it


def parse_state(raw: bytes, stamp_ns: int) -> TelloState:
    """Parse one state packet (SDK 1.3 or 2.0) into a TelloState stamped ``stamp_ns``.

    Raises StateParseError (a DecodeError) with a ``reason`` for empty, binary (e.g. starting with
    0xCC), truncated, malformed, incomplete or non-numeric packets. Unknown extra keys are ignored.
    """
    # Fast path: the exact field order every Tello sends (one regex match, numbers only digits).
    body = raw.rstrip()
    m = _FAST_13.fullmatch(body)
    if m is not None:
        return _build(stamp_ns, "1.3", list(map(float, m.groups())), None, raw)
    m = _FAST_20.fullmatch(body)
    if m is not None:
        g = list(map(float, m.groups()))
        return _build(stamp_ns, "2.0", g[7:], g[:7], raw)
    return _parse_general(raw, stamp_ns)


def _parse_general(raw: bytes, stamp_ns: int) -> TelloState:
    if not raw:
        raise StateParseError(StateRejectReason.EMPTY, "empty packet")
    if raw[0] == 0xCC:
        raise StateParseError(StateRejectReason.BINARY, f"binary packet starting 0x{raw[:4].hex()}")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise StateParseError(StateRejectReason.BINARY, f"non-ASCII packet {_clip(raw)}") from None
    text = text.strip()
    if not text:
        raise StateParseError(StateRejectReason.EMPTY, "whitespace-only packet")
    if not text.isprintable():
        raise StateParseError(StateRejectReason.BINARY, f"control characters in {_clip(text)}")
    if not text.endswith(";"):
        # A real packet ends every pair with ';': a cut one may end mid-number and still parse as one.
        raise StateParseError(StateRejectReason.TRUNCATED, f"no final ';' in {text[-24:]!r}")
    parts = text[:-1].split(";")
    bad = next((part for part in parts if ":" not in part), None)
    if bad is not None:
        raise StateParseError(StateRejectReason.MALFORMED, f"part {_clip(bad)}")
    fields = {key.strip(): value for key, _, value in (part.partition(":") for part in parts)}
    if len(fields) != len(parts) or "" in fields:
        raise StateParseError(StateRejectReason.MALFORMED, "duplicated or empty key")
    missing = [k for k in _REQUIRED if k not in fields]
    if missing:
        raise StateParseError(StateRejectReason.MISSING_FIELD, f"missing {', '.join(missing)}")
    values = [_float(fields, k) for k in _REQUIRED]
    mission: list[float] | None = None
    if "mid" in fields:
        absent = [k for k in _MISSION if k not in fields]
        if absent:
            raise StateParseError(StateRejectReason.MISSING_FIELD, f"SDK 2.0 packet missing {', '.join(absent)}")
        mpry = fields["mpry"].split(",")
        if len(mpry) != 3:
            raise StateParseError(StateRejectReason.BAD_VALUE, f"mpry:{_clip(fields['mpry'])}")
        mission = [_float(fields, k) for k in ("mid", "x", "y", "z")] + [_num("mpry", v) for v in mpry]
    return _build(stamp_ns, "1.3" if mission is None else "2.0", values, mission, raw)


def _build(stamp_ns: int, sdk: str, values: list[float], mission: list[float] | None, raw: bytes) -> TelloState:
    """TelloState from the 16 required numbers (``_REQUIRED`` order) and the 7 of SDK 2.0
    (mid, x, y, z, mpry pitch, roll, yaw), converting units and signs (see the module docstring)."""
    _check_ranges(values, _REQUIRED, _RANGES, raw)
    pitch, roll, yaw, vgx, vgy, vgz, templ, temph, tof, h, bat, baro, flight_s, agx, agy, agz = values
    pad_id = -1
    pad_pos: tuple[float, float, float] | None = None
    pad_rpy: tuple[float, float, float] | None = None
    if mission is not None:
        _check_ranges(mission, _MISSION_NAMES, _MISSION_RANGES, raw)
        mid, px, py, pz, mp, mr, my = mission
        if not mid.is_integer():
            raise StateParseError(StateRejectReason.BAD_VALUE, f"mid {mid} is not an integer in {_clip(raw)}")
        pad_id = int(mid)
        if pad_id >= 1:
            pad_pos = (px / 100.0, py / 100.0, pz / 100.0)
            pad_rpy = (math.radians(mr), -math.radians(mp), -math.radians(my))
    return TelloState(
        stamp_ns=stamp_ns,
        sdk=sdk,
        roll_rad=math.radians(roll),
        pitch_rad=-math.radians(pitch),
        yaw_rad=-math.radians(yaw),
        velocity_mps=(vgx / 10.0, -vgy / 10.0, -vgz / 10.0),
        accel_mps2=(agx * _G_PER_MG, -agy * _G_PER_MG, -agz * _G_PER_MG),
        tof_m=tof / 100.0,
        height_m=h / 100.0,
        baro_m=baro,
        battery_frac=bat / 100.0,
        flight_time_s=flight_s,
        temp_low_c=templ,
        temp_high_c=temph,
        mission_pad_id=pad_id,
        mission_pad_position_m=pad_pos,
        mission_pad_rpy_rad=pad_rpy,
    )


def _check_ranges(
    values: list[float], names: tuple[str, ...], ranges: tuple[tuple[float, float], ...], raw: bytes
) -> None:
    lows, highs = _BOUNDS[ranges]
    if all(map(operator.le, lows, values)) and all(map(operator.le, values, highs)):
        return  # every packet a Tello sends: two loops in C (the Python loop below costs 3 us a packet)
    for v, name, (lo, hi) in zip(values, names, ranges, strict=True):
        if not lo <= v <= hi:  # also false for NaN
            raise StateParseError(StateRejectReason.BAD_VALUE, f"{name} {v:g} outside {lo:g}..{hi:g} in {_clip(raw)}")


@dataclass(frozen=True)
class StateStats:
    """Counters of a StateReceiver. ``rejected`` maps each reason to its count (a snapshot copy)."""

    received: int  # packets from the drone's address
    parsed: int
    foreign: int  # packets from another address, dropped before parsing
    rejected: dict[StateRejectReason, int] = field(default_factory=dict)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


class StateReceiver:
    """Receives state packets on ``local_addr`` in a thread, keeping the newest parsed TelloState.

    Only packets from ``drone_ip`` are accepted (None accepts any sender). Every accepted packet goes to
    ``observer.on_state(stamp_ns, raw, state or None)``; bad input is counted under its reason, never
    fatal, and so is any other exception the parser raises (``UNEXPECTED``, logged). An observer's
    exception is kept and re-raised by ``check()`` while reception goes on. Only a socket error ends the
    thread, and ``check()`` re-raises it (as WorkerFailed). ``clock`` gives monotonic ns.
    """

    def __init__(
        self,
        drone_ip: str | None,
        local_addr: tuple[str, int] = ("0.0.0.0", 8890),
        observer: LinkObserver | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._drone_ip = drone_ip
        self._observer = observer
        self._clock = clock
        self._sock = bind_udp(local_addr, "state")
        self._sock.settimeout(0.1)
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._latest: TelloState | None = None
        self._received = 0
        self._parsed = 0
        self._foreign = 0
        self._rejected: dict[StateRejectReason, int] = {}
        self._error: BaseException | None = None
        self._observer_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tello-state", daemon=True)
        self._thread.start()

    @property
    def local_addr(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def latest(self) -> TelloState | None:
        """The newest successfully parsed state, or None before the first one."""
        with self._lock:
            return self._latest

    def wait_state(self, timeout_s: float, after_stamp_ns: int = -1) -> TelloState | None:
        """Block until a state newer than ``after_stamp_ns`` arrives; None on timeout."""
        with self._cond:
            return wait_newer(self._cond, lambda: self._latest, lambda s: s.stamp_ns > after_stamp_ns, timeout_s,
                              self._raise_if_failed)

    def stats(self) -> StateStats:
        with self._lock:
            return StateStats(self._received, self._parsed, self._foreign, dict(self._rejected))

    def check(self) -> None:
        """Re-raise a failure of the receive thread (WorkerFailed, the cause attached)."""
        with self._lock:
            self._raise_if_failed()

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise WorkerFailed(f"state receiver failed: {self._error!r}") from self._error
        if self._observer_error is not None:
            raise WorkerFailed(f"state observer failed: {self._observer_error!r}") from self._observer_error

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def _run(self) -> None:
        # Only the socket ends this loop (its failure is kept for check()); whatever one packet does to
        # the parser is counted and logged in _handle, and the next packet is read.
        try:
            for raw, addr in datagrams(self._sock, self._stop, 4096):
                try:
                    self._handle(raw, addr[0], self._clock())
                except Exception as e:  # a bug outside the parser: the same treatment as one inside it
                    self._count_unexpected(raw, e)
        except OSError as e:
            if not self._stop.is_set():  # closing the socket while receiving is the normal way out
                log.error("state receiver stopped: %r", e)
                with self._lock:
                    self._error = e
                    self._cond.notify_all()

    def _handle(self, raw: bytes, sender_ip: str, stamp_ns: int) -> None:
        if self._drone_ip is not None and sender_ip != self._drone_ip:
            with self._lock:
                self._foreign += 1
            return
        state: TelloState | None
        try:
            state = parse_state(raw, stamp_ns)
        except StateParseError as e:
            state = None
            with self._lock:
                self._received += 1
                self._rejected[e.reason] = self._rejected.get(e.reason, 0) + 1
        except Exception as e:  # one packet must never stop reception, even through a parser bug
            state = None
            with self._lock:
                self._received += 1
            self._count_unexpected(raw, e)
        else:
            with self._lock:
                self._received += 1
                self._parsed += 1
                self._latest = state
                self._cond.notify_all()
        if self._observer is not None:
            try:
                self._observer.on_state(stamp_ns, raw, state)
            except Exception as e:  # an observer bug must not stop reception; check() reports it
                with self._lock:
                    first, self._observer_error = self._observer_error is None, self._observer_error or e
                if first:  # once: a broken observer fails on every packet
                    log.exception("state observer failed")

    def _count_unexpected(self, raw: bytes, e: Exception) -> None:
        reason = StateRejectReason.UNEXPECTED
        with self._lock:
            self._rejected[reason] = n = self._rejected.get(reason, 0) + 1
        if n <= 3 or n % 1000 == 0:  # a bug: say so, but a sender repeating the packet must not flood the log
            log.error("state packet %s raised %r (%d such so far); skipped", _clip(raw), e, n, exc_info=n == 1)

    @property
    def observer_error(self) -> BaseException | None:
        """The first exception an observer raised (reception continued), or None."""
        with self._lock:
            return self._observer_error
