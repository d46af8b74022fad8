"""State packets: exact SI conversion of SDK 1.3 and 2.0, every kind of bad packet, the receiver thread."""

from __future__ import annotations

import math
import random
import socket
import time

import pytest
from conftest import free_udp_port
from fakes import REAL_STATE_13, REAL_STATE_20, Recorder

from tellonav.errors import DecodeError, WorkerFailed
from tellonav.messages import LinkObserver, TelloState
from tellonav.tello.state import StateParseError, StateReceiver, StateRejectReason, parse_state

G = 9.80665
LIVE_13 = (
    b"pitch:-4;roll:7;yaw:-93;vgx:5;vgy:-3;vgz:2;templ:61;temph:64;tof:52;h:40;bat:76;baro:148.27;time:13;"
    b"agx:-71.00;agy:122.00;agz:-998.00;\r\n"
)


def test_sdk13_packet_converts_exactly_to_si_flu() -> None:
    s = parse_state(LIVE_13, 123)
    assert s.stamp_ns == 123 and s.sdk == "1.3"
    assert s.roll_rad == pytest.approx(math.radians(7))
    assert s.pitch_rad == pytest.approx(math.radians(4))  # Tello pitch -4 (nose down) -> +4 deg about +y (left)
    assert s.yaw_rad == pytest.approx(math.radians(93))  # Tello yaw clockwise + -> FLU counter-clockwise +
    assert s.velocity_mps == pytest.approx((0.5, 0.3, -0.2))  # dm/s, forward-right-down -> m/s FLU
    assert s.accel_mps2 == pytest.approx((-71 * G / 1000, -122 * G / 1000, 998 * G / 1000))
    assert s.tof_m == pytest.approx(0.52)
    assert s.height_m == pytest.approx(0.40)
    assert s.baro_m == pytest.approx(148.27)  # metres, not the SDK document's cm
    assert s.battery_frac == pytest.approx(0.76)
    assert s.flight_time_s == 13.0
    assert (s.temp_low_c, s.temp_high_c) == (61.0, 64.0)
    assert s.mission_pad_id == -1 and s.mission_pad_position_m is None and s.mission_pad_rpy_rad is None


def test_real_sdk20_packet() -> None:
    s = parse_state(REAL_STATE_20, 7)
    assert s.sdk == "2.0"
    assert s.mission_pad_id == -1 and s.mission_pad_position_m is None
    assert s.accel_mps2[2] == pytest.approx(1004 * G / 1000)  # at rest: +g up
    assert s.accel_mps2[1] == pytest.approx(-28 * G / 1000)
    assert s.pitch_rad == pytest.approx(math.radians(-3))
    assert s.roll_rad == pytest.approx(math.radians(-1))
    assert s.tof_m == pytest.approx(0.10) and s.battery_frac == pytest.approx(0.51)
    assert parse_state(REAL_STATE_13, 7) == TelloState(**{**s.__dict__, "sdk": "1.3"})


def test_sdk20_mission_pad_detected() -> None:
    raw = REAL_STATE_20.replace(b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;", b"mid:4;x:50;y:-20;z:100;mpry:1,2,-30;")
    s = parse_state(raw, 0)
    assert s.mission_pad_id == 4
    assert s.mission_pad_position_m == pytest.approx((0.5, -0.2, 1.0))
    # mpry is pitch,roll,yaw in degrees -> (roll, pitch, yaw) radians with the attitude's sign flips
    assert s.mission_pad_rpy_rad == pytest.approx((math.radians(2), math.radians(-1), math.radians(30)))


@pytest.mark.parametrize(
    "raw",
    [
        LIVE_13,
        REAL_STATE_20,
        REAL_STATE_20.replace(b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;", b"mid:4;x:50;y:-20;z:100;mpry:1,2,-30;"),
    ],
)
def test_any_field_order_parses_the_same(raw: bytes) -> None:
    # The canonical order takes a fast path; any other order, extra keys or spaces the general one.
    pairs = raw.strip().rstrip(b";").split(b";")
    shuffled = b";".join(reversed(pairs)) + b";extra:1;\r\n"
    assert parse_state(shuffled, 5) == parse_state(raw, 5)
    assert parse_state(b" " + raw.replace(b";", b"; ") + b"  ", 5) == parse_state(raw, 5)


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        (b"", StateRejectReason.EMPTY),
        (b"\r\n", StateRejectReason.EMPTY),
        (b"\xcc\x58\x00\x7c\x68\x54\x00\xe4\x01\xc2\x16", StateRejectReason.BINARY),
        (b"pitch:3;roll:\xff;", StateRejectReason.BINARY),
        (b"pitch:3;\x00roll:1;", StateRejectReason.BINARY),
        (b"pitch:3;roll:-1;ya", StateRejectReason.TRUNCATED),
        (REAL_STATE_13[:-4], StateRejectReason.TRUNCATED),  # cut inside agz's number: would parse as -1004.0
        (b"hello", StateRejectReason.TRUNCATED),
        (b"hello;", StateRejectReason.MALFORMED),
        (b"pitch:3;pitch:3;" + REAL_STATE_13, StateRejectReason.MALFORMED),
        (REAL_STATE_13.replace(b"bat:51;", b""), StateRejectReason.MISSING_FIELD),
        (REAL_STATE_13.split(b"agx")[0], StateRejectReason.MISSING_FIELD),
        (REAL_STATE_20.replace(b"mpry:0,0,0;", b""), StateRejectReason.MISSING_FIELD),
        (REAL_STATE_13.replace(b"bat:51", b"bat:abc"), StateRejectReason.BAD_VALUE),
        (REAL_STATE_13.replace(b"bat:51", b"bat:151"), StateRejectReason.BAD_VALUE),
        (REAL_STATE_13.replace(b"tof:10", b"tof:nan"), StateRejectReason.BAD_VALUE),
        (REAL_STATE_13.replace(b"h:0", b"h:"), StateRejectReason.BAD_VALUE),
        (REAL_STATE_20.replace(b"mpry:0,0,0", b"mpry:0,0"), StateRejectReason.BAD_VALUE),
        (REAL_STATE_20.replace(b"mpry:0,0,0", b"mpry:0,x,0"), StateRejectReason.BAD_VALUE),
        (REAL_STATE_20.replace(b"mid:-1", b"mid:inf"), StateRejectReason.BAD_VALUE),
        (REAL_STATE_13.replace(b"yaw:0", b"yaw:1e999"), StateRejectReason.BAD_VALUE),
    ],
)
def test_bad_packets_raise_state_parse_error(raw: bytes, reason: StateRejectReason) -> None:
    with pytest.raises(StateParseError) as info:
        parse_state(raw, 0)
    assert info.value.reason is reason
    assert isinstance(info.value, DecodeError)


def test_every_truncation_of_a_real_packet_is_rejected() -> None:
    core = REAL_STATE_20.rstrip()
    for n in range(len(core)):
        with pytest.raises(StateParseError):
            parse_state(core[:n], 0)
    assert parse_state(core, 0).sdk == "2.0"


def test_random_corruption_never_escapes_as_another_exception() -> None:
    rng = random.Random(20240611)
    parsed = rejected = 0
    for _ in range(3000):
        raw = bytearray(REAL_STATE_20)
        for _ in range(rng.randint(1, 4)):
            raw[rng.randrange(len(raw))] = rng.randrange(256)
        try:
            parse_state(bytes(raw), 0)
            parsed += 1
        except StateParseError:
            rejected += 1
    assert rejected > 2000  # most corruptions are caught...
    assert parsed + rejected == 3000  # ...and none raised anything but StateParseError


def _wait(cond, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)


def test_receiver_keeps_newest_counts_rejects_and_filters_sender() -> None:
    port = free_udp_port()
    obs = Recorder()
    rx = StateReceiver("127.0.0.1", ("127.0.0.1", port), observer=obs)
    newest = LIVE_13
    packets = [REAL_STATE_20, b"\xcc\x58\x00\x7c\x68", b"garbage;", REAL_STATE_13[:40], newest, b"\xccab"]
    try:
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as drone,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
        ):
            drone.bind(("127.0.0.1", 0))
            stranger.bind(("127.0.0.5", 0))
            stranger.sendto(REAL_STATE_20, ("127.0.0.1", port))
            for raw in packets:
                drone.sendto(raw, ("127.0.0.1", port))
                time.sleep(0.002)
            _wait(lambda: rx.stats().received == len(packets))
            _wait(lambda: rx.stats().foreign == 1)
        st = rx.stats()
        assert st.parsed == 2 and st.rejected_total == 4
        assert st.rejected == {
            StateRejectReason.BINARY: 2,
            StateRejectReason.MALFORMED: 1,
            StateRejectReason.MISSING_FIELD: 1,
        }
        latest = rx.latest()
        assert latest is not None and latest.yaw_rad == pytest.approx(math.radians(93))
        assert [raw for _, raw, _ in obs.states] == packets  # every accepted packet, parsed or not
        assert [s is None for _, _, s in obs.states] == [False, True, True, True, False, True]
        rx.check()
    finally:
        rx.close()


def test_receiver_socket_error_is_reraised_by_check() -> None:
    rx = StateReceiver(None, ("127.0.0.1", 0))
    try:
        rx._sock.close()  # simulate the OS failing the socket under the thread
        _wait(lambda: not rx._thread.is_alive())
        with pytest.raises(WorkerFailed):
            rx.check()
        with pytest.raises(WorkerFailed):
            rx.wait_state(0.5)
    finally:
        rx.close()


def test_observer_failure_is_reported_and_reception_continues() -> None:
    class Broken(LinkObserver):
        def on_state(self, stamp_ns: int, raw: bytes, state: TelloState | None) -> None:
            raise RuntimeError("observer bug")

    port = free_udp_port()
    rx = StateReceiver(None, ("127.0.0.1", port), observer=Broken())
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as drone:
            for _ in range(3):
                drone.sendto(REAL_STATE_20, ("127.0.0.1", port))
            _wait(lambda: rx.stats().parsed == 3)
        assert rx.latest() is not None
        with pytest.raises(WorkerFailed, match="observer bug"):
            rx.check()
    finally:
        rx.close()
