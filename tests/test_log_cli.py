"""``tellonav log info`` on a small log made of real Tello data, ``log info`` and ``log recover`` on a
damaged log, and clear one-line errors for unusable files (the CLI run as a process)."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import run_tellonav

from tellonav.cliargs import default_log_path
from tellonav.log import FlightLogWriter, open_log
from tellonav.messages import CommandOutcome, CommandRecord
from tellonav.tello.state import parse_state
from tellonav.tello.video import H264Reassembler
from tellonav.testdata import split_lp32

# A real SDK 2.0 state line (ECOSYSTEM-NOTES) and real replies of a Tello.
REAL_STATE = (
    b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:3;roll:-1;yaw:0;vgx:0;vgy:0;vgz:0;templ:50;temph:54;tof:10;h:0;"
    b"bat:51;baro:147.94;time:0;agx:54.00;agy:28.00;agz:-1004.00;\r\n"
)


def _real_packets(testdata: Path) -> list[bytes]:
    return split_lp32((testdata / "tello_video" / "test_packets.lp32").read_bytes())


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
    res = run_tellonav("log", "info", str(path))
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
    js = run_tellonav("log", "info", "--json", str(path))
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
    res = run_tellonav("log", "info", str(bad))
    assert res.returncode == 1
    assert res.stdout == ""
    assert res.stderr.startswith(f"tellonav: error: {bad}: ")
    assert expected in res.stderr
    assert "Traceback" not in res.stderr


def _chunk_data_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each chunk's compressed data, by the MCAP record layout of an intact file."""
    spans, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        body, end = pos + 9, pos + 9 + length
        if opcode == 0x06:  # chunk: start, end, uncompressed size, CRC, compression (prefixed), data (prefixed)
            (clen,) = struct.unpack_from("<I", data, body + 28)
            spans.append((body + 32 + clen + 8, end))
        if opcode == 0x02:  # footer
            break
        pos = end
    return spans


def _flip_in_chunk(data: bytes, k: int) -> bytes:
    """``data`` with one byte in the middle of chunk ``k``'s compressed data inverted."""
    import zstandard

    a, b = _chunk_data_spans(data)[k]
    out = bytearray(data)
    out[(a + b) // 2] ^= 0xFF
    try:
        changed = zstandard.decompress(bytes(out[a:b])) != zstandard.decompress(data[a:b])
    except zstandard.ZstdError:
        changed = True  # no longer decompresses at all
    assert changed
    return bytes(out)


def _state_log(path: Path, n: int, chunk_ns: int = 200_000_000) -> None:
    with FlightLogWriter.open(path, chunk_duration_ns=chunk_ns) as w:
        w.write_run_info(seed=3, command_line="tellonav test")
        for i in range(n):
            w.on_state(i * 10_000_000, b"pitch:%d;" % i * 20, None)


def test_info_and_recover_on_a_damaged_log_as_processes(tmp_path: Path) -> None:
    log = tmp_path / "flipped.mcap"
    _state_log(log, 300)  # 3 s of 100 Hz raw state: 15 chunks of 20 messages
    data = log.read_bytes()
    assert len(_chunk_data_spans(data)) == 15
    log.write_bytes(_flip_in_chunk(data, 7))

    res = run_tellonav("log", "info", str(log))
    assert res.returncode == 0, res.stderr
    assert "closed cleanly  yes" not in res.stdout
    assert "closed cleanly  NO: DAMAGED: 1 of 15 chunks fail their checks" in res.stdout
    assert "lost 20 messages (exact) and 0.190 s of log time (exact)" in res.stdout
    assert "1 chunk lost with 20 messages (exact) from 1.400 s to 1.590 s (counted by its message index)" in res.stdout
    assert "messages        280 from 0.000 s to 2.990 s" in res.stdout

    js = json.loads(run_tellonav("log", "info", "--json", str(log)).stdout)
    assert (js["closed_cleanly"], js["damaged"], js["writer_finished"]) == (False, True, True)
    assert (js["damaged_chunks"], js["chunk_count"], js["message_count"]) == (1, 14, 280)
    assert (js["lost_messages"], js["lost_messages_bound"], js["lost_seconds"]) == (20, "exact", pytest.approx(0.19))
    [damage] = js["damage"]
    assert (damage["what"], damage["lost_start_ns"], damage["lost_end_ns"]) == ("chunk", 1_400_000_000, 1_590_000_000)

    fixed = tmp_path / "out" / "fixed.mcap"
    rec = run_tellonav("log", "recover", str(log), "--out", str(fixed))
    assert rec.returncode == 0, rec.stderr
    assert rec.stdout.startswith(f"tellonav log recover: wrote 280 messages (2.990 s) to {fixed}\n")
    assert "the source is damaged: 1 of 15 chunks fail their checks; lost 20 messages (exact)" in rec.stdout
    with open_log(fixed) as r:
        assert r.closed_cleanly
        raw = [m.payload.raw for m in r.messages()]
    assert raw == [b"pitch:%d;" % i * 20 for i in range(300) if not 140 <= i < 160]
    assert [p.name for p in fixed.parent.iterdir()] == ["fixed.mcap"]  # nothing half-written left beside it

    # an existing --out (perhaps another flight's log) is never overwritten without --force
    before = fixed.read_bytes()
    again = run_tellonav("log", "recover", str(log), "--out", str(fixed))
    assert again.returncode == 1 and "exists; give another --out, or --force" in again.stderr
    assert fixed.read_bytes() == before
    assert run_tellonav("log", "recover", str(log), "--out", str(fixed), "--force").returncode == 0


def test_a_log_whose_only_chunk_is_damaged_cannot_be_recovered(tmp_path: Path) -> None:
    log = tmp_path / "one_chunk.mcap"
    with FlightLogWriter.open(log) as w:
        for i in range(50):
            w.on_state(i * 1000, b"pitch:%d;" % i * 20, None)
    log.write_bytes(_flip_in_chunk(log.read_bytes(), 0))
    out = tmp_path / "x.mcap"
    res = run_tellonav("log", "recover", str(log), "--out", str(out))
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.startswith(f"tellonav: error: {log}: corrupt flight log: nothing in it can be recovered")
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert not out.exists()


@pytest.mark.parametrize("command", ["info", "recover"])
@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (
            lambda p: p.write_bytes(b"pitch:0;roll:0;yaw:0;\n" * 20),
            "not an MCAP flight log (no MCAP magic at its start)",
        ),
        (lambda p: p.mkdir(), "cannot open the flight log"),
        (lambda p: None, "cannot open the flight log"),
        (lambda p: p.write_bytes(b""), "not an MCAP flight log (empty file)"),
    ],
    ids=["not MCAP", "a directory", "missing", "empty"],
)
def test_unusable_input_fails_in_one_line(
    tmp_path: Path, command: str, make: Callable[[Path], object], expected: str
) -> None:
    bad = tmp_path / "bad.mcap"
    make(bad)
    out = tmp_path / "out.mcap"
    res = run_tellonav("log", command, str(bad), *(["--out", str(out)] if command == "recover" else []))
    assert res.returncode == 1
    assert res.stdout == ""
    assert res.stderr.startswith(f"tellonav: error: {bad}: ")
    assert expected in res.stderr
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert not out.exists()


def test_default_log_path_is_utc_stamped() -> None:
    import datetime as dt

    p = default_log_path("record", dt.datetime(2026, 12, 13, 11, 45, 22, tzinfo=dt.UTC))
    assert p == Path("logs/20261213T114522Z-record.mcap")
