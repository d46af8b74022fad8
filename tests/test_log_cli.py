"""``tellonav log info`` on a small log made of real Tello data, and clear errors for bad files."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from tellonav.log import FlightLogWriter, open_log
from tellonav.log.cli import default_log_path
from tellonav.messages import CommandOutcome, CommandRecord
from tellonav.tello.state import parse_state
from tellonav.tello.video import H264Reassembler

# A real SDK 2.0 state line (ECOSYSTEM-NOTES) and real replies of a Tello.
REAL_STATE = (
    b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:3;roll:-1;yaw:0;vgx:0;vgy:0;vgz:0;templ:50;temph:54;tof:10;h:0;"
    b"bat:51;baro:147.94;time:0;agx:54.00;agy:28.00;agz:-1004.00;\r\n"
)


def _tellonav(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tellonav.cli", *args], capture_output=True, text=True, timeout=120, check=False
    )


def _real_packets(testdata: Path) -> list[bytes]:
    data = (testdata / "tello_video" / "test_packets.lp32").read_bytes()
    packets, i = [], 0
    while i < len(data):
        (n,) = struct.unpack(">I", data[i : i + 4])
        packets.append(data[i + 4 : i + 4 + n])
        i += 4 + n
    return packets


@pytest.fixture
def real_log(testdata: Path, tmp_path: Path) -> tuple[Path, int]:
    """A log as `tellonav record` would write it from the real Tello's UDP payloads (30 ms apart per
    frame is not known, so payloads are stamped 1 ms apart) plus real state packets and replies."""
    path = tmp_path / "real.mcap"
    reassembler = H264Reassembler()
    units = 0
    with FlightLogWriter.open(path) as w:
        w.on_command(CommandRecord("command", 0, "ok", 12_000_000, CommandOutcome.OK))
        w.on_command(CommandRecord("streamon", 20_000_000, "ok", 31_000_000, CommandOutcome.OK))
        for k in range(12):
            stamp = 50_000_000 + k * 100_000_000
            w.on_state(stamp, REAL_STATE, parse_state(REAL_STATE, stamp))
        for i, payload in enumerate(_real_packets(testdata)):
            for unit in reassembler.feed(payload, 40_000_000 + i * 1_000_000):
                w.on_access_unit(unit)
                units += 1
        for unit in reassembler.flush():
            w.on_access_unit(unit)
            units += 1
    return path, units


def test_info_on_a_real_small_log(real_log: tuple[Path, int]) -> None:
    import av

    path, units = real_log
    res = _tellonav("log", "info", str(path))
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "closed cleanly  yes" in out
    lines = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith("  /")}
    assert lines["/tello/state"][1] == "12" and lines["/tello/state_raw"][1] == "12"
    assert lines["/tello/commands"][1] == "2"
    n_video = int(lines["/tello/video"][1])
    assert lines["/tello/video"][-1] == "protobuf/foxglove.CompressedVideo"
    assert n_video == units
    # The logged access units decode to the 68 pictures FFmpeg finds in test.h264 (the capture has
    # damaged stretches whose units decode to nothing, as they do from the raw file).
    codec = av.CodecContext.create("h264", "r")
    pictures = 0
    with open_log(path) as r:
        for m in r.messages(topics="/tello/video"):
            pictures += len(codec.decode(av.Packet(m.payload.data)))
        states = [m.payload for m in r.messages(topics="/tello/state")]
    pictures += len(codec.decode(None))
    assert pictures == 68
    assert states[0].battery_frac == 0.51 and states[0].accel_mps2[2] > 9.8  # SI, forward-left-up
    js = _tellonav("log", "info", "--json", str(path))
    summary = json.loads(js.stdout)
    assert summary["closed_cleanly"] and summary["message_count"] == 12 + 12 + 2 + units


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"", "not an MCAP flight log (empty file)"),
        (b"pitch:0;roll:0;yaw:0;\n" * 20, "not an MCAP flight log (no MCAP magic at its start)"),
        (b"\x89MCAP0\r\n" + b"\x77" * 64, "corrupt flight log"),
    ],
)
def test_info_on_a_bad_file_fails_clearly(tmp_path: Path, content: bytes, expected: str) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    res = _tellonav("log", "info", str(bad))
    assert res.returncode == 1
    assert res.stdout == ""
    assert res.stderr.startswith(f"tellonav: error: {bad}: ")
    assert expected in res.stderr
    assert "Traceback" not in res.stderr


def test_info_on_a_missing_file_and_a_damaged_chunk(tmp_path: Path) -> None:
    res = _tellonav("log", "info", str(tmp_path / "nope.mcap"))
    assert res.returncode == 1 and "cannot open the flight log" in res.stderr
    good = tmp_path / "good.mcap"
    with FlightLogWriter.open(good) as w:
        for i in range(50):
            w.on_state(i * 1000, b"pitch:%d;" % i * 20, None)
    data = bytearray(good.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside the chunk: its CRC no longer matches
    good.write_bytes(bytes(data))
    res = _tellonav("log", "recover", str(good), "--out", str(tmp_path / "x.mcap"))
    assert res.returncode == 1 and "corrupt flight log" in res.stderr


def test_default_log_path_is_utc_stamped() -> None:
    import datetime as dt

    p = default_log_path(dt.datetime(2026, 12, 13, 11, 45, 22, tzinfo=dt.UTC))
    assert p == Path("logs/2026-12-13T11-45-22Z.mcap")
