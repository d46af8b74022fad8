"""Hostile and absurd input (issue 8): no datagram, reply or byte stream makes a parser raise anything but
its own error, return a non-finite or impossible value, or stop a receiving thread; the flight's valid
packets are all still parsed and recorded.

Property tests run with hypothesis on a fixed seed (``derandomize``) and a small budget."""

from __future__ import annotations

import logging
import math
import random
import re
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path

import av
import numpy as np
import pytest
from conftest import free_udp_port, start_tellonav
from fakes import REAL_STATE_13, REAL_STATE_20, FakeDrone
from hypothesis import given, settings
from hypothesis import strategies as st
from test_tello_video import encode_stream, read_lp32, run, tello_datagrams

from tellonav.errors import ReplyParseError
from tellonav.log import open_log
from tellonav.messages import AccessUnit, LinkObserver, TelloState
from tellonav.tello import protocol as p
from tellonav.tello import state as state_module
from tellonav.tello.state import StateParseError, StateReceiver, StateRejectReason, parse_state
from tellonav.tello.video import (
    MAX_UNIT_BYTES,
    MAX_UNIT_NALS,
    H264Decoder,
    H264Reassembler,
    VideoReceiver,
)

G = 9.80665


def budget(n: int) -> settings:
    """A fixed, small hypothesis budget on a fixed seed, writing no example database."""
    return settings(max_examples=n, deadline=None, derandomize=True, database=None)


# ---------------------------------------------------------------- state packets

# The documented limits (tellonav/tello/state.py), stated again here so that a change to them shows.
LIMITS = {
    "pitch": (-180, 180), "roll": (-180, 180), "yaw": (-180, 180),
    "vgx": (-500, 500), "vgy": (-500, 500), "vgz": (-500, 500),
    "templ": (-50, 150), "temph": (-50, 150),
    "tof": (-10000, 10000), "h": (-10000, 10000),
    "bat": (0, 100), "baro": (-20000, 20000), "time": (0, 1_000_000),
    "agx": (-16000, 16000), "agy": (-16000, 16000), "agz": (-16000, 16000),
    "mid": (-2, 8), "x": (-500, 500), "y": (-500, 500), "z": (-500, 500),
}  # fmt: skip
KEYS_13 = [k for k in LIMITS if k not in ("mid", "x", "y", "z")]


def packet(values: dict[str, str], sdk20: bool = True, mpry: str = "0,0,0") -> bytes:
    """A state packet in the Tello's field order from ``values`` (missing fields: REAL_STATE_20's)."""
    base = dict(part.split(":", 1) for part in REAL_STATE_20.decode().strip().rstrip(";").split(";"))
    base.update(values)
    base["mpry"] = mpry
    keys = (["mid", "x", "y", "z", "mpry"] if sdk20 else []) + KEYS_13
    return ("".join(f"{k}:{base[k]};" for k in keys) + "\r\n").encode()


def assert_sane(s: TelloState) -> None:
    """Every number finite and within what a Tello can report, in SI."""
    numbers: list[float] = []
    for f in fields(s):
        v = getattr(s, f.name)
        if isinstance(v, tuple):
            numbers += v
        elif isinstance(v, float):
            numbers.append(v)
    assert all(math.isfinite(v) for v in numbers)
    assert all(abs(a) <= math.pi + 1e-12 for a in (s.roll_rad, s.pitch_rad, s.yaw_rad))
    assert all(abs(v) <= 50.0 for v in s.velocity_mps)
    assert all(abs(a) <= 16 * G + 1e-9 for a in s.accel_mps2)
    assert abs(s.tof_m) <= 100.0 and abs(s.height_m) <= 100.0 and abs(s.baro_m) <= 20000.0
    assert 0.0 <= s.battery_frac <= 1.0 and 0.0 <= s.flight_time_s <= 1e6
    assert -50.0 <= s.temp_low_c <= 150.0 and -50.0 <= s.temp_high_c <= 150.0
    assert -2 <= s.mission_pad_id <= 8
    if s.mission_pad_position_m is not None:
        assert all(abs(v) <= 5.0 for v in s.mission_pad_position_m)
    if s.mission_pad_rpy_rad is not None:
        assert all(abs(a) <= math.pi + 1e-12 for a in s.mission_pad_rpy_rad)


def parse_or_reject(raw: bytes) -> TelloState | None:
    """parse_state, which may only return a sane state or raise StateParseError."""
    try:
        s = parse_state(raw, 0)
    except StateParseError as e:
        assert isinstance(e.reason, StateRejectReason) and "\n" not in str(e) and len(str(e)) < 200
        return None
    assert_sane(s)
    return s


HOSTILE_NUMBERS = [
    "9" * 400, "-" + "9" * 400, "9" * 400 + ".5", "inf", "-inf", "nan", "NaN", "Infinity", "1e400", "1e308",
    "-1e400", "1_0", "0x10", "+5", " ", "", "--1", "1..2", "1e", ".", "-", "1,5", "\u0663",
]  # fmt: skip


@pytest.mark.parametrize("key", list(LIMITS))
@pytest.mark.parametrize("value", HOSTILE_NUMBERS)
def test_absurd_numbers_in_any_field_are_rejected_as_bad_values(key: str, value: str) -> None:
    raw = packet({key: value}) if value != "\u0663" else packet({key: "3"}).replace(b":3;", "\u0663".encode())
    with pytest.raises(StateParseError) as info:
        parse_state(raw, 0)
    assert info.value.reason in (StateRejectReason.BAD_VALUE, StateRejectReason.BINARY, StateRejectReason.MALFORMED)


def test_the_issue_packet_400_digit_mid_is_a_bad_value_not_an_overflow() -> None:
    raw = REAL_STATE_20.replace(b"mid:-1", b"mid:" + b"9" * 400)
    with pytest.raises(StateParseError) as info:
        parse_state(raw, 0)
    assert info.value.reason is StateRejectReason.BAD_VALUE
    assert len(str(info.value)) < 200  # the message quotes the packet, not all 400 digits


@pytest.mark.parametrize("key", list(LIMITS))
def test_each_limit_is_inclusive_and_one_past_it_is_rejected(key: str) -> None:
    lo, hi = LIMITS[key]
    for v in (lo, hi):
        s = parse_or_reject(packet({key: str(v)}))
        assert s is not None, f"{key}:{v} must parse"
    for v in (lo - 1, hi + 1):
        with pytest.raises(StateParseError) as info:
            parse_state(packet({key: str(v)}), 0)
        assert info.value.reason is StateRejectReason.BAD_VALUE


def test_mission_pad_id_must_be_an_integer_and_mpry_within_180() -> None:
    with pytest.raises(StateParseError, match=r"mid 1\.5 is not an integer"):
        parse_state(packet({"mid": "1.5"}), 0)
    assert parse_state(packet({"mid": "3"}, mpry="-180,180,90"), 0).mission_pad_rpy_rad == pytest.approx(
        (math.radians(180), math.radians(180), math.radians(-90))
    )
    for mpry in ("181,0,0", "0,-181,0", "0,0,1e400", "0,0,nan"):
        with pytest.raises(StateParseError) as info:
            parse_state(packet({"mid": "3"}, mpry=mpry), 0)
        assert info.value.reason is StateRejectReason.BAD_VALUE
    # the documented sentinels: detection off / no pad
    off = parse_state(packet({"mid": "-2", "x": "-200", "y": "-200", "z": "-200"}), 0)
    none = parse_state(packet({"mid": "-1", "x": "-100", "y": "-100", "z": "-100"}, mpry="-1,-1,-1"), 0)
    assert (off.mission_pad_id, none.mission_pad_id) == (-2, -1) and off.mission_pad_position_m is None


@budget(400)
@given(st.binary(max_size=700))
def test_random_bytes_are_parsed_sanely_or_rejected(raw: bytes) -> None:
    parse_or_reject(raw)


number_text = st.one_of(
    st.sampled_from(HOSTILE_NUMBERS[:-1]),
    st.floats().map(repr),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.text(alphabet="0123456789-.eE+_ infa", max_size=40),
)


@budget(400)
@given(
    st.sampled_from([REAL_STATE_20, REAL_STATE_13]),
    st.lists(st.tuples(st.sampled_from([*LIMITS, "mpry"]), number_text), min_size=1, max_size=4),
)
def test_mutated_real_packets_are_parsed_sanely_or_rejected(base: bytes, edits: list[tuple[str, str]]) -> None:
    raw = base
    for key, value in edits:
        raw = re.sub(
            rb"(^|;)" + key.encode() + rb":[^;]*;", rb"\g<1>" + key.encode() + b":" + value.encode() + b";", raw
        )
    parse_or_reject(raw)


@budget(300)
@given(st.sampled_from([REAL_STATE_20, REAL_STATE_13]), st.lists(st.tuples(st.integers(0, 300), st.binary(max_size=8))))
def test_spliced_real_packets_are_parsed_sanely_or_rejected(base: bytes, splices: list[tuple[int, bytes]]) -> None:
    raw = bytearray(base)
    for at, data in splices:
        raw[at : at + len(data) // 2] = data  # replace some bytes, insert the rest
    parse_or_reject(bytes(raw))


def in_range(key: str) -> st.SearchStrategy[int]:
    lo, hi = LIMITS[key]
    return st.integers(lo, hi)


@budget(150)
@given(st.fixed_dictionaries({k: in_range(k) for k in LIMITS}), st.tuples(*[st.integers(-180, 180)] * 3))
def test_every_packet_within_the_limits_parses_exactly(v: dict[str, int], mpry: tuple[int, int, int]) -> None:
    s = parse_state(packet({k: str(x) for k, x in v.items()}, mpry=",".join(map(str, mpry))), 0)
    assert_sane(s)
    assert s.roll_rad == pytest.approx(math.radians(v["roll"])) and s.yaw_rad == pytest.approx(-math.radians(v["yaw"]))
    assert s.velocity_mps == pytest.approx((v["vgx"] / 10, -v["vgy"] / 10, -v["vgz"] / 10))
    assert s.accel_mps2 == pytest.approx((v["agx"] * G / 1000, -v["agy"] * G / 1000, -v["agz"] * G / 1000))
    assert (s.tof_m, s.height_m, s.baro_m) == pytest.approx((v["tof"] / 100, v["h"] / 100, v["baro"]))
    assert s.battery_frac == pytest.approx(v["bat"] / 100) and s.flight_time_s == v["time"]
    assert s.mission_pad_id == v["mid"]
    assert (s.mission_pad_position_m is None) == (v["mid"] < 1)


# ---------------------------------------------------------------- the state receiver under fire


def poisoned_packets(rng: random.Random) -> list[bytes]:
    return [
        REAL_STATE_20.replace(b"mid:-1", b"mid:" + b"9" * 400),  # the issue's packet
        REAL_STATE_20.replace(b"tof:10", b"tof:inf"),
        REAL_STATE_20.replace(b"yaw:0", b"yaw:nan"),
        REAL_STATE_20.replace(b"agx:54.00", b"agx:1e400"),
        REAL_STATE_13.replace(b"baro:147.94", b"baro:" + b"1" * 300),
        REAL_STATE_20.replace(b"bat:51", b"bat:-inf"),
        b"\xcc\x58\x00\x7c\x68\x54\x00\xe4\x01\xc2\x16",  # a binary 0xCC packet
        b"\xcc" + rng.randbytes(200),
        b"",
        REAL_STATE_20[:57],  # truncated
        REAL_STATE_20[: len(REAL_STATE_20) - 5],
        b"pitch:" + b"9" * 60000 + b";",  # huge: longer than the receive buffer
        b"x:1;" * 1000,
        "pitch:\u0663;roll:é;".encode(),  # non-ASCII
        b"\xff\xfe" + REAL_STATE_20,
        rng.randbytes(1400),
    ]


def valid_packet(i: int) -> bytes:
    """The i-th valid packet of a run: its motor time tells it apart."""
    return REAL_STATE_20.replace(b"time:0", f"time:{1000 + i}".encode())


class StateLog(LinkObserver):
    def __init__(self) -> None:
        self.calls: list[tuple[bytes, TelloState | None]] = []
        self.lock = threading.Lock()

    def on_state(self, stamp_ns: int, raw: bytes, state: TelloState | None) -> None:
        with self.lock:
            self.calls.append((raw, state))


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)


def send_all(packets: list[bytes], to: tuple[str, int], src_ip: str = "127.0.0.1") -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((src_ip, 0))
        for raw in packets:
            s.sendto(raw, to)
            time.sleep(0.001 if len(raw) < 8000 else 0.01)  # paced: the receive buffer never overflows


def test_state_receiver_parses_every_valid_packet_among_poisoned_ones() -> None:
    rng = random.Random(8)
    poison = poisoned_packets(rng)
    sequence: list[bytes] = []
    for i in range(60):
        sequence.append(valid_packet(i))
        sequence.append(poison[i % len(poison)])
    port = free_udp_port()
    obs = StateLog()
    rx = StateReceiver("127.0.0.1", ("127.0.0.1", port), observer=obs)
    try:
        send_all(sequence, ("127.0.0.1", port))
        wait_for(lambda: rx.stats().received == len(sequence))
        st_ = rx.stats()
        assert rx._thread.is_alive()
        rx.check()
        latest = rx.latest()
    finally:
        rx.close()
    assert st_.parsed == 60 and st_.rejected_total == 60 and st_.foreign == 0
    assert StateRejectReason.UNEXPECTED not in st_.rejected
    assert st_.rejected[StateRejectReason.BAD_VALUE] >= 6 and st_.rejected[StateRejectReason.BINARY] >= 3
    parsed = [s for _, s in obs.calls if s is not None]
    assert [s.flight_time_s for s in parsed] == [1000.0 + i for i in range(60)]  # every one, in order
    assert [raw for raw, s in obs.calls if s is None][:3] == poison[:3]  # the rest still reach the log raw
    assert latest is not None and latest.flight_time_s == 1059.0


def test_an_unexpected_parser_exception_is_counted_logged_and_reception_goes_on(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    real_parse = state_module.parse_state

    def buggy(raw: bytes, stamp_ns: int) -> TelloState:
        if raw.startswith(b"BUG"):
            raise ZeroDivisionError("a bug in the parser")
        return real_parse(raw, stamp_ns)

    monkeypatch.setattr(state_module, "parse_state", buggy)
    port = free_udp_port()
    rx = StateReceiver(None, ("127.0.0.1", port))
    try:
        with caplog.at_level(logging.ERROR, logger="tellonav.tello.state"):
            send_all([b"BUG1", valid_packet(0), b"BUG2", valid_packet(1)], ("127.0.0.1", port))
            wait_for(lambda: rx.stats().received == 4)
        st_ = rx.stats()
        assert st_.parsed == 2 and st_.rejected == {StateRejectReason.UNEXPECTED: 2}
        assert rx._thread.is_alive()
        rx.check()  # a skipped packet is not a failure of the receiver
        assert [bool(r.exc_info) for r in caplog.records] == [True, False]  # traceback once
        assert "ZeroDivisionError" in caplog.records[0].getMessage()
    finally:
        rx.close()


# ---------------------------------------------------------------- `tellonav record` under fire


def test_record_keeps_every_valid_packet_among_poisoned_ones_and_exits_0(tmp_path: Path) -> None:
    rng = random.Random(88)
    poison = poisoned_packets(rng)
    state_port, video_port = free_udp_port(), free_udp_port()
    out = tmp_path / "hostile.mcap"
    with FakeDrone("127.0.0.1") as drone:
        warming = threading.Event()
        warming.set()

        def warm_up() -> None:  # until the recorder has connected (it waits for a first state packet)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                while warming.is_set():
                    s.sendto(REAL_STATE_20, ("127.0.0.1", state_port))
                    time.sleep(0.02)

        sender = threading.Thread(target=warm_up, daemon=True)
        sender.start()
        rec = start_tellonav(
            "record", "--drone", "127.0.0.1", "--cmd-port", str(drone.port), "--local-ip", "127.0.0.1",
            "--local-cmd-port", "0", "--state-port", str(state_port), "--video-port", str(video_port), "--out", out,
        )  # fmt: skip
        try:
            assert rec.stdout is not None
            started = rec.stdout.readline()
            warming.clear()
            sender.join()
            assert "recording 127.0.0.1" in started, rec.stderr.read() if rec.poll() is not None else started
            sequence: list[bytes] = []
            for i in range(40):
                sequence.append(valid_packet(i))
                sequence.append(poison[i % len(poison)])
            video_garbage = [rng.randbytes(rng.choice([0, 1, 700, 1460, 3000, 60000])) for _ in range(30)]
            video_garbage += [b"\x00\x00\x00\x01\x67" + rng.randbytes(1455) for _ in range(10)]
            send_all(video_garbage, ("127.0.0.1", video_port))
            send_all(sequence, ("127.0.0.1", state_port))
            time.sleep(0.5)
            assert rec.poll() is None, rec.stderr.read()  # still recording
            rec.send_signal(signal.SIGINT)
            stdout, stderr = rec.communicate(timeout=30)
        finally:
            if rec.poll() is None:
                rec.kill()
                rec.wait()
    assert rec.returncode == 0, stderr
    assert f"closed {out}" in stdout
    with open_log(out) as r:
        assert r.summary().closed_cleanly
        states = [m.payload for m in r.messages(topics="/tello/state")]
        raws = [m.payload for m in r.messages(topics="/tello/state_raw")]
    times = [s.flight_time_s for s in states if s.flight_time_s >= 1000]
    assert times == [1000.0 + i for i in range(40)]  # every valid packet, once, in order
    raw_texts = [r.raw for r in raws]
    i0 = raw_texts.index(valid_packet(0))
    scripted = raw_texts[i0:]
    assert len(scripted) == len(sequence)  # nothing sent was lost, parsed or not
    for sent, logged in zip(sequence, scripted, strict=True):
        assert logged == sent[:4096]  # the huge one as the receiver read it
    assert [r.parsed for r in raws[i0:]] == [True, False] * 40


# ---------------------------------------------------------------- read replies


def _finite(out: object) -> bool:
    if isinstance(out, tuple):
        return all(_finite(x) for x in out)
    if isinstance(out, dict):
        return all(_finite(x) for x in out.values())
    if isinstance(out, float):
        return math.isfinite(out)
    return isinstance(out, (int, str))


def _in_range(parser: Callable[[str], object], out: object) -> bool:
    checks: dict[Callable[[str], object], Callable[[object], bool]] = {
        p.parse_height_m: lambda v: abs(v) <= 100.0,  # type: ignore[arg-type]
        p.parse_tof_m: lambda v: abs(v) <= 100.0,  # type: ignore[arg-type]
        p.parse_baro_m: lambda v: abs(v) <= 20000.0,  # type: ignore[arg-type]
        p.parse_duration_s: lambda v: 0.0 <= v <= 1e6,  # type: ignore[operator]
        p.parse_speed_mps: lambda v: 0.0 <= v <= 50.0,  # type: ignore[operator]
        p.parse_fraction: lambda v: 0.0 <= v <= 1.0,  # type: ignore[operator]
        p.parse_temperature_c: lambda v: all(-50.0 <= t <= 150.0 for t in v),  # type: ignore[attr-defined]
        p.parse_int: lambda v: -(2**31) <= v < 2**31,  # type: ignore[operator]
        p.parse_attitude_rad: lambda v: all(abs(a) <= math.pi + 1e-12 for a in v),  # type: ignore[attr-defined]
        p.parse_acceleration_mps2: lambda v: all(abs(a) <= 16 * G + 1e-9 for a in v),  # type: ignore[attr-defined]
        p.parse_sdk_version: lambda v: 0 < len(v) <= 32 and v.isprintable(),  # type: ignore[attr-defined]
    }
    check = checks.get(parser)
    return check is None or check(out)


PARSERS: list[Callable[[str], object]] = [
    p.parse_quantity, p.parse_height_m, p.parse_tof_m, p.parse_baro_m, p.parse_duration_s, p.parse_speed_mps,
    p.parse_fraction, p.parse_temperature_c, p.parse_int, p.parse_key_values, p.parse_attitude_rad,
    p.parse_acceleration_mps2, p.parse_sdk_version,
]  # fmt: skip


def check_reply(parser: Callable[[str], object], reply: str) -> None:
    try:
        out = parser(reply)
    except ReplyParseError as e:
        assert "\n" not in str(e) and len(str(e)) < 200  # one readable line, whatever the reply
        return
    if isinstance(out, p.Quantity):
        out = (out.low, out.high)
    assert _finite(out), (reply, out)
    assert _in_range(parser, out), (reply, out)


unit = st.sampled_from(["", "dm", "cm", "mm", "m", "s", "C", "c", "%", "x", "cm/s", " dm", "\u00b0C"])
reply_number = st.one_of(number_text, st.floats(allow_nan=True, allow_infinity=True).map(lambda f: f"{f:f}"))
replies = st.one_of(
    st.text(max_size=300),
    st.builds(lambda n, u: n + u, reply_number, unit),
    st.builds(lambda a, b, u: f"{a}~{b}{u}", reply_number, reply_number, unit),
    st.lists(
        st.tuples(st.sampled_from(["pitch", "roll", "yaw", "agx", "agy", "agz", "PITCH", "", "p1"]), reply_number),
        max_size=5,
    ).map(lambda kv: "".join(f"{k}:{v};" for k, v in kv)),
)


@budget(600)
@given(st.sampled_from(PARSERS), replies)
def test_reply_parsers_raise_only_reply_parse_error_and_return_only_sane_values(parser, reply: str) -> None:
    check_reply(parser, reply)


@budget(300)
@given(st.text(max_size=400), st.sampled_from(["battery?", "attitude?", "temp?", "sn?", "takeoff", "speed 50", ""]))
def test_reply_classification_never_raises(reply: str, command: str) -> None:
    assert isinstance(p.classify_reply(reply), p.ReplyKind)
    assert isinstance(p.looks_like_value(reply), bool)
    assert isinstance(p.reply_plausible(command, reply), bool)
    assert isinstance(p.is_repeat_safe(reply), bool)


# Each parser with the replies it must refuse ("was": what it returned or raised before issue 8).
ABSURD_REPLIES = {
    p.parse_int: ["9" * 400, str(2**31)],  # was OverflowError
    p.parse_quantity: ["9" * 400],  # was Quantity(inf, inf)
    p.parse_height_m: ["9" * 400 + "dm", "1001dm"],  # was inf
    p.parse_tof_m: ["100001mm"],
    p.parse_baro_m: ["20001"],
    p.parse_temperature_c: ["9" * 400 + "~1C", "-51~60C", "58~151C"],  # was (inf, 1)
    p.parse_speed_mps: ["-1.0", "5001.0"],
    p.parse_duration_s: ["-1s", "1000001s"],
    p.parse_fraction: ["\u0668\u0667"],  # Arabic-Indic 87: float() reads it
    p.parse_attitude_rad: [
        "pitch:nan;roll:0;yaw:0;",  # was NaN
        "pitch:inf;roll:0;yaw:0;", "pitch:1e400;roll:0;yaw:0;", "pitch:181;roll:0;yaw:0;",
        "pitch:1;pitch:2;roll:0;yaw:0;",
    ],
    p.parse_acceleration_mps2: ["agx:16001;agy:0;agz:0;", "agx:1_0;agy:0;agz:0;"],
    p.parse_key_values: ["a:1;" * 100, ":1;"],  # longer than any reply
    p.parse_sdk_version: ["", "\x00\x01", "2" * 100],
}  # fmt: skip


@pytest.mark.parametrize(("parser", "reply"), [(f, r) for f, replies in ABSURD_REPLIES.items() for r in replies])
def test_absurd_replies_raise_reply_parse_error(parser, reply: str) -> None:
    with pytest.raises(ReplyParseError):
        parser(reply)


def test_replies_at_the_limits_still_parse() -> None:
    assert p.parse_attitude_rad("pitch:-180;roll:180;yaw:180;") == pytest.approx((math.pi, math.pi, -math.pi))
    assert p.parse_acceleration_mps2("agx:16000;agy:-16000;agz:0;") == pytest.approx((16 * G, 16 * G, 0.0))
    assert p.parse_int(str(2**31 - 1)) == 2**31 - 1 and p.parse_int(str(-(2**31))) == -(2**31)
    assert p.parse_baro_m("-20000") == -20000.0 and p.parse_height_m("1000dm") == pytest.approx(100.0)
    assert p.parse_temperature_c("-50~150C") == (-50.0, 150.0) and p.parse_duration_s("1000000s") == 1e6
    assert p.parse_sdk_version(" 30\r\n") == "3.0" and p.parse_sdk_version("v2.0.1") == "v2.0.1"


@pytest.mark.parametrize(
    "reply",
    [
        "a:1  " * 20 + "!",  # the key:value shape backtracked exponentially on this (years at 20 pairs)
        "1" + " " * 60000 + "x!",
        "a:1" + " " * 60000 + "!",
        "pitch:0;" * 8000,
        "5" * 65000,
    ],
)
def test_pathological_replies_are_judged_at_once(reply: str) -> None:
    t0 = time.perf_counter()
    for command in ("battery?", "temp?", "attitude?", "takeoff"):
        p.reply_plausible(command, reply)
    p.looks_like_value(reply)
    for parser in PARSERS:
        check_reply(parser, reply)
    assert time.perf_counter() - t0 < 0.5


# ---------------------------------------------------------------- H.264


@pytest.fixture(scope="module")
def synthetic() -> tuple[list[tuple[int, bytes]], list[np.ndarray]]:
    """A 40-picture stream with a keyframe every 10, as Tello datagrams (picture, bytes), and its pictures."""
    units = encode_stream()
    d = av.CodecContext.create("h264", "r")
    ref = [f.to_ndarray(format="bgr24") for u in units for f in d.decode(av.Packet(u))]
    assert len(ref) == 40
    return tello_datagrams(units), ref


@pytest.fixture(scope="module")
def synthetic_units(synthetic) -> list[AccessUnit]:
    units, _, r, _ = run([g for _, g in synthetic[0]])
    assert r.stats().keyframes == 4
    return units


def assert_units_well_formed(units: list[AccessUnit]) -> None:
    for u in units:
        assert u.data.startswith((b"\x00\x00\x01", b"\x00\x00\x00\x01")) and len(u.data) <= MAX_UNIT_BYTES + 64


datagrams = st.lists(st.binary(max_size=3000), max_size=40)


@budget(200)
@given(datagrams, st.booleans())
def test_reassembler_takes_any_datagrams(payloads: list[bytes], tello_packets: bool) -> None:
    r = H264Reassembler(tello_packets=tello_packets)
    units = [u for i, g in enumerate(payloads) for u in r.feed(g, i)] + r.flush()
    assert_units_well_formed(units)
    st_ = r.stats()
    assert st_.payloads == len(payloads) and st_.bytes_in == sum(map(len, payloads))
    assert st_.units == len(units)


def mutate(rng: random.Random, grams: list[bytes], n: int) -> list[bytes]:
    """``n`` hostile datagrams made from ``grams``: random bytes, flipped bytes, cuts, empties and giants."""
    out = []
    for _ in range(n):
        kind = rng.randrange(6)
        g = bytearray(rng.choice(grams))
        if kind == 0:
            g = bytearray(rng.randbytes(rng.randint(1, 3000)))
        elif kind == 1:
            for _ in range(rng.randint(1, 16)):
                g[rng.randrange(len(g))] = rng.randrange(256)
        elif kind == 2:
            g = g[: rng.randint(0, len(g))]
        elif kind == 3:
            g = bytearray()
        elif kind == 4:
            g = bytearray(b"\x00\x00\x00\x01" + bytes([rng.choice([0x65, 0x67, 0x68, 0x41, 0x06])])) + g
        else:
            g = bytearray(rng.randbytes(60000))
        out.append(bytes(g))
    return out


@budget(25)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.floats(0.0, 1.0))
def test_garbage_anywhere_in_a_stream_and_pictures_resume_at_the_next_keyframe(
    synthetic, seed: int, n_garbage: int, where: float
) -> None:
    grams, ref = synthetic
    data = [g for _, g in grams]
    last_gop = next(i for i, (k, _) in enumerate(grams) if k == 30)  # the first datagram of picture 30
    at = int(where * last_gop)
    hostile = data[:at] + mutate(random.Random(seed), data, n_garbage) + data[at:]
    units, frames, _, _ = run(hostile)
    assert_units_well_formed(units)
    assert len(frames) >= 10
    for got, want in zip(frames[-10:], ref[30:], strict=True):  # the last group decodes exactly
        assert np.array_equal(got.image, want)


def test_one_stray_giant_datagram_costs_at_most_the_picture_it_lands_in(synthetic) -> None:
    grams, ref = synthetic
    data = [g for _, g in grams]
    at = next(i for i, (k, _) in enumerate(grams) if k == 5)
    _, frames, r, _ = run(data[:at] + [random.Random(3).randbytes(3000)] + data[at:])
    # Once the largest datagram ever seen was the full size: every picture after the stray was a "gap".
    assert r.stats().gaps <= 1
    assert len(frames) >= 35
    for got, want in zip(frames[-30:], ref[10:], strict=True):
        assert np.array_equal(got.image, want)


def test_a_nal_that_never_ends_and_endless_parameter_sets_are_dropped_with_bounded_memory(synthetic) -> None:
    grams, ref = synthetic
    r, d = H264Reassembler(), H264Decoder()
    endless = [b"\x00\x00\x00\x01\x41" + b"\xff" * 1455] + [b"\xff" * 1460] * (MAX_UNIT_BYTES // 1460 + 50)
    sps_flood = [b"\x00\x00\x00\x01\x67\x42\x00\x1e"] * (MAX_UNIT_NALS + 10)
    frames = []
    for i, g in enumerate(endless + sps_flood + [g for _, g in grams]):
        for u in r.feed(g, i):
            frames += d.decode(u)
        assert len(r._buf) <= MAX_UNIT_BYTES + 1460 and len(r._au) <= MAX_UNIT_NALS
    st_ = r.stats()
    assert st_.oversized == 2
    assert len(frames) == 40  # the whole real stream after them
    assert all(np.array_equal(a.image, b) for a, b in zip(frames, ref, strict=True))


@budget(40)
@given(st.lists(st.tuples(st.binary(max_size=4000), st.booleans()), max_size=12), st.integers(0, 2**32 - 1))
def test_decoder_takes_any_units_and_decodes_the_next_keyframe_exactly(
    synthetic, synthetic_units, garbage: list[tuple[bytes, bool]], seed: int
) -> None:
    _, ref = synthetic
    rng = random.Random(seed)
    d = H264Decoder()
    mutated = []
    for u in rng.sample(synthetic_units, 4):
        data = bytearray(u.data)
        for _ in range(rng.randint(1, 20)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        mutated.append(AccessUnit(0, bytes(data), u.keyframe))
    for unit in [AccessUnit(0, g, k) for g, k in garbage] + mutated + [AccessUnit(0, b"", True)]:
        for f in d.decode(unit):
            assert f.image.ndim == 3 and f.image.shape[2] == 3
    first = d.decode(synthetic_units[0])
    second = d.decode(synthetic_units[1])
    assert len(first) == 1 and np.array_equal(first[0].image, ref[0])
    assert len(second) == 1 and np.array_equal(second[0].image, ref[1])


def test_an_empty_unit_does_not_leave_the_decoder_at_end_of_stream(synthetic, synthetic_units) -> None:
    _, ref = synthetic
    d = H264Decoder()
    assert len(d.decode(synthetic_units[0])) == 1
    assert d.decode(AccessUnit(0, b"", True)) == []  # an empty av.Packet is FFmpeg's end of stream
    assert d.decode(synthetic_units[1]) == []  # dropped: a keyframe is awaited
    frames = d.decode(synthetic_units[10])  # the next keyframe
    assert len(frames) == 1 and np.array_equal(frames[0].image, ref[10])
    assert d.stats().errors == 1


def test_a_picture_larger_than_full_hd_is_refused_before_decoding(synthetic, synthetic_units) -> None:
    from fractions import Fraction

    enc = av.CodecContext.create("libx264", "w")
    enc.width, enc.height, enc.pix_fmt = 2560, 1440, "yuv420p"
    enc.time_base = Fraction(1, 30)
    enc.options = {"preset": "ultrafast", "tune": "zerolatency"}
    f = av.VideoFrame.from_ndarray(np.zeros((1440, 2560, 3), np.uint8), format="bgr24")
    f.pts = 0
    big = b"".join(bytes(pk) for pk in enc.encode(f)) + b"".join(bytes(pk) for pk in enc.encode(None))
    d = H264Decoder()
    assert d.decode(AccessUnit(0, big, True)) == []
    assert d.stats().errors == 1
    frames = d.decode(synthetic_units[0])
    assert len(frames) == 1 and np.array_equal(frames[0].image, synthetic[1][0])


def test_mutated_real_tello_stream_never_raises_and_decodes_again(testdata: Path) -> None:
    path = testdata / "tello_video" / "test_packets.lp32"
    if not path.is_file():
        pytest.skip(f"Tello recording not found at {path}")
    packets = read_lp32(path)[:400]
    _, clean, _, _ = run(packets)
    assert len(clean) > 20

    @budget(8)
    @given(st.integers(0, 2**32 - 1), st.integers(1, 40))
    def hostile_run(seed: int, n: int) -> None:
        rng = random.Random(seed)
        hostile = list(packets)
        for _ in range(n):
            hostile.insert(rng.randrange(len(hostile)), mutate(rng, packets, 1)[0])
        units, frames, _, _ = run(hostile + packets)  # then the real stream again, from its keyframe
        assert_units_well_formed(units)
        for got, want in zip(frames[-len(clean) :], clean, strict=True):
            assert np.array_equal(got.image, want.image)

    hostile_run()


# ---------------------------------------------------------------- the video receiver under fire


def test_video_receiver_survives_garbage_and_its_own_bugs_and_keeps_decoding(synthetic) -> None:
    grams, ref = synthetic
    data = [g for _, g in grams]
    port = free_udp_port()
    rx = VideoReceiver("127.0.0.1", ("127.0.0.1", port), queue_size=256)
    real_feed, real_decode = rx._reassembler.feed, rx._decoder.decode
    bugs = {"feed": 1, "decode": 1}

    def buggy_feed(payload: bytes, stamp_ns: int) -> list[AccessUnit]:
        if payload == b"BUG" and bugs["feed"]:
            bugs["feed"] -= 1
            raise IndexError("a reassembler bug")
        return real_feed(payload, stamp_ns)

    def buggy_decode(unit: AccessUnit) -> list:
        if bugs["decode"] and unit.keyframe:
            bugs["decode"] -= 1
            raise KeyError("a decoder bug")
        return real_decode(unit)

    rx._reassembler.feed = buggy_feed  # type: ignore[method-assign]
    rx._decoder.decode = buggy_decode  # type: ignore[method-assign]
    try:
        hostile = mutate(random.Random(11), data, 40) + [b"BUG"]
        send_all(hostile + data, ("127.0.0.1", port))
        wait_for(lambda: rx.stats().decoder.units >= 30, timeout_s=10.0)
        last = rx.wait_frame(-1, timeout_s=5.0)
        wait_for(lambda: rx.latest() is not None and np.array_equal(rx.latest().image, ref[-1]), timeout_s=5.0)
        st_ = rx.stats()
        assert rx._rx.is_alive() and rx._dec.is_alive()
        rx.check()
    finally:
        rx.close()
    assert last is not None
    assert st_.errors == 2  # the two injected bugs, each logged and skipped
    assert st_.packets == len(hostile) + len(data)
    assert st_.decoder.pictures >= 20  # the first keyframe met the decoder bug; the other three decoded
