"""A recorder killed with SIGKILL mid-write leaves a log that is read up to its last complete chunk,
reported as not closed cleanly, and that ``tellonav log recover`` turns into a clean file; with a
damaged chunk as well, the log is reported damaged and recovered without that chunk."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

from conftest import run_tellonav

from tellonav.log import open_log
from tellonav.log.topics import STATE, STATE_RAW

# The writer process: 100 Hz of state with simulated stamps (chunks of 0.2 s of log time), paced by a short
# real sleep so the test can kill it mid-flight. It reports how many messages are flushed to the file.
WRITER = r"""
import sys, time
from tellonav.log import FlightLogWriter
from tellonav.messages import TelloState

w = FlightLogWriter.open(sys.argv[1], chunk_duration_ns=200_000_000)
last = -1
i = 0
while True:
    stamp = i * 10_000_000
    s = TelloState(stamp, "2.0", 0.001 * i, 0.0, 0.5, (0.1, 0.0, 0.0), (0.0, 0.0, 9.81), 0.4, 0.4, 148.0,
                   0.8, i / 100, 50.0, 53.0)
    w.on_state(stamp, f"seq:{i};".encode(), s)
    i += 1
    if w.messages_flushed != last:
        last = w.messages_flushed
        print(last, flush=True)
    time.sleep(0.001)
"""


def test_sigkill_mid_write_then_info_and_recover(tmp_path: Path) -> None:
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(log)], stdout=subprocess.PIPE, text=True, env={**os.environ}
    )
    flushed = 0
    try:
        deadline = time.monotonic() + 60
        assert proc.stdout is not None
        while flushed < 400 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            flushed = int(line)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert flushed >= 400, "the writer never flushed 400 messages"

    # The file ends mid-data: no footer, so the seeking reader cannot be used.
    with open_log(log) as r:
        s = r.summary()
        assert not s.closed_cleanly
        # every message of the completed chunks: at least what was flushed when we last heard,
        # at most one more chunk (the kill may land after a flush we did not read yet)
        assert flushed <= s.recovered_messages <= flushed + 2 * 2 * 20 + 10
        raw = [m.payload.raw for m in r.messages(topics=STATE_RAW)]
        n = len(raw)
        assert raw == [f"seq:{i};".encode() for i in range(n)]  # exactly the first n, in order
        states = [m.payload for m in r.messages(topics=STATE)]
        assert [st.stamp_ns for st in states] == [i * 10_000_000 for i in range(n)]
        assert s.message_count == 2 * n

    info = run_tellonav("log", "info", str(log))
    assert info.returncode == 0, info.stderr
    assert "closed cleanly  NO" in info.stdout
    assert f"{2 * n} messages read from" in info.stdout
    assert "/tello/state_raw" in info.stdout

    fixed = tmp_path / "fixed.mcap"
    rec = run_tellonav("log", "recover", str(log), "--out", str(fixed))
    assert rec.returncode == 0, rec.stderr
    info2 = run_tellonav("log", "info", "--json", str(fixed))
    assert info2.returncode == 0, info2.stderr
    summary = json.loads(info2.stdout)
    assert summary["closed_cleanly"] is True
    assert summary["message_count"] == 2 * n
    with open_log(fixed) as r:
        assert r.closed_cleanly
        assert [m.payload.raw for m in r.messages(topics=STATE_RAW)] == raw

    # The killed log with one bit flipped in a middle chunk (0.2 s of log time: 40 messages) as well.
    data = log.read_bytes()
    chunks = _chunk_records(data)
    hurt = tmp_path / "killed_and_flipped.mcap"
    hurt.write_bytes(_invert_a_byte(data, *chunks[len(chunks) // 2]))
    info3 = run_tellonav("log", "info", str(hurt))
    assert info3.returncode == 0, info3.stderr
    assert "closed cleanly  NO: DAMAGED: 1 of" in info3.stdout and "the writer did not finish" in info3.stdout
    with open_log(hurt) as r:
        s3 = r.summary()
        assert s3.damaged_chunks == 1 and not s3.writer_finished
        assert (s3.lost_messages, s3.message_count) == (40, 2 * n - 40)  # counted by its surviving message index
        kept = [m.payload.raw for m in r.messages(topics=STATE_RAW)]
    assert len(kept) == n - 20 and set(kept) < set(raw)
    fixed2 = tmp_path / "fixed2.mcap"
    rec2 = run_tellonav("log", "recover", str(hurt), "--out", str(fixed2))
    assert rec2.returncode == 0, rec2.stderr
    assert "lost 40 messages (exact)" in rec2.stdout
    with open_log(fixed2) as r:
        assert r.closed_cleanly and [m.payload.raw for m in r.messages(topics=STATE_RAW)] == kept


def _invert_a_byte(data: bytes, start: int, end: int) -> bytes:
    """``data`` with the first byte from the middle of the chunk record at [start, end) inverted whose
    inversion changes what its compressed data decompresses to (zstd ignores a few padding bits)."""
    import zstandard

    (clen,) = struct.unpack_from("<I", data, start + 9 + 28)
    a = start + 9 + 32 + clen + 8
    for off in range((a + end) // 2, end):
        out = bytearray(data)
        out[off] ^= 0xFF
        try:
            if zstandard.decompress(bytes(out[a:end])) == zstandard.decompress(data[a:end]):
                continue
        except zstandard.ZstdError:
            pass  # no longer decompresses at all
        return bytes(out)
    raise AssertionError("no byte of the chunk changes what it decompresses to")


def _chunk_records(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each complete chunk record of an MCAP file, by its record layout."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > len(data):
            break
        if opcode == 0x06:
            out.append((pos, pos + 9 + length))
        pos += 9 + length
    return out
