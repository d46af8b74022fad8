"""Damaged flight logs (issue 8): a log written by FlightLogWriter, damaged in controlled, seeded ways,
is reported damaged (or not closed cleanly, for a killed writer); its messages are read from every chunk
that checks out; ``recover_log`` writes a valid file holding every message of every undamaged chunk
and says what the damage lost. The expected messages come from mcap's own reader on the intact file,
the recovered file is read back with mcap's own CRC-checking reader."""

from __future__ import annotations

import io
import random
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from tellonav.errors import LogError
from tellonav.log import FlightLogWriter, open_log
from tellonav.log.recovery import recover_log
from tellonav.log.summary import Bound
from tellonav.messages import AccessUnit, CommandOutcome, CommandRecord, TelloState

SEED = 8_2026
CHUNK_NS = 200_000_000
STATE_HZ = 100
FPS = 30
SECONDS = 6

Msg = tuple[str, int, bytes]  # topic, log time, data


def _state(stamp_ns: int, i: int) -> TelloState:
    return TelloState(stamp_ns, "2.0", roll_rad=0.001 * i, pitch_rad=0.0, yaw_rad=0.5, velocity_mps=(0.1, 0.0, 0.0),
                      accel_mps2=(0.0, 0.0, 9.81), tof_m=0.4, height_m=0.4, baro_m=148.0, battery_frac=0.8,
                      flight_time_s=i / 100, temp_low_c=50.0, temp_high_c=53.0)  # fmt: skip


def _write_log(path: Path, *, state_hz: int = STATE_HZ, fps: int = FPS, chunk_ns: int = CHUNK_NS) -> None:
    """State at ``state_hz`` (parsed and raw), incompressible video at ``fps``, two commands, run info and
    an attachment: chunks of ``chunk_ns`` of log time, as a live recorder writes them."""
    rng = random.Random(SEED)
    with FlightLogWriter.open(path, chunk_duration_ns=chunk_ns) as w:
        w.write_run_info(seed=SEED, command_line="tellonav test")
        w.attach("course.yaml", b"name: c\n", media_type="application/yaml")
        w.on_command(CommandRecord("command", 0, "ok", 2_000_000, CommandOutcome.OK))
        events: list[tuple[int, int, str]] = [
            (i * 1_000_000_000 // state_hz, i, "state") for i in range(SECONDS * state_hz)
        ]
        events += [(k * 1_000_000_000 // fps, k, "video") for k in range(SECONDS * fps)]
        for stamp, i, kind in sorted(events):
            if kind == "state":
                w.on_state(stamp, f"seq:{i};".encode(), _state(stamp, i))
            else:
                w.on_access_unit(
                    AccessUnit(stamp, b"\x00\x00\x00\x01\x41" + rng.randbytes(rng.randrange(300, 900)), False)
                )
        w.on_command(
            CommandRecord("land", SECONDS * 1_000_000_000, "ok", SECONDS * 1_000_000_000 + 5, CommandOutcome.OK)
        )


@dataclass(frozen=True)
class ChunkRef:
    """A chunk of the intact file: its record's bytes, its compressed data's bytes, its messages."""

    offset: int
    end: int
    data_start: int
    messages: tuple[Msg, ...]


@dataclass(frozen=True)
class Layout:
    chunks: tuple[ChunkRef, ...]
    all_messages: tuple[Msg, ...]  # in log-time order, file order among equal stamps
    metadata_names: tuple[str, ...]
    attachment_names: tuple[str, ...]


def _layout(data: bytes) -> Layout:
    """Chunks and messages of an intact log, found with mcap's own record classes."""
    summary = SeekingReader(io.BytesIO(data), validate_crcs=True).get_summary()
    assert summary is not None
    topic = {cid: ch.topic for cid, ch in summary.channels.items()}
    chunks, pos = [], 8
    while True:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        body, end = pos + 9, pos + 9 + length
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[body:end])))
            msgs = tuple(
                (topic[r.channel_id], r.log_time, bytes(r.data))
                for r in breakup_chunk(chunk, validate_crc=True)
                if isinstance(r, Message)
            )
            (clen,) = struct.unpack_from("<I", data, body + 28)
            chunks.append(ChunkRef(pos, end, body + 32 + clen + 8, msgs))
        if opcode == Opcode.FOOTER:
            break
        pos = end
    ordered = sorted((m for c in chunks for m in c.messages), key=lambda m: m[1])  # stable: file order
    return Layout(
        tuple(chunks),
        tuple(ordered),
        tuple(m.name for m in summary.metadata_indexes),
        tuple(a.name for a in summary.attachment_indexes),
    )


@pytest.fixture(scope="module")
def intact(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, Layout]:
    path = tmp_path_factory.mktemp("damage") / "intact.mcap"
    _write_log(path)
    data = path.read_bytes()
    return data, _layout(data)


def _untouched(layout: Layout, a: int, b: int) -> list[Msg]:
    """Every message of every chunk whose record does not overlap bytes [a, b) of the intact file."""
    keep = [m for c in layout.chunks if c.end <= a or c.offset >= b for m in c.messages]
    return sorted(keep, key=lambda m: m[1])


def _touched(layout: Layout, a: int, b: int) -> list[ChunkRef]:
    return [c for c in layout.chunks if c.offset < b and c.end > a]


def _read_back(path: Path) -> list[Msg]:
    """Messages of a log by mcap's own seeking reader, which checks every CRC (a valid file or an error)."""
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        return [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in reader.iter_messages(log_time_order=True)]


def _typed(path: Path) -> list[tuple[str, int]]:
    with open_log(path) as r:
        return [(m.topic, m.log_time_ns) for m in r.messages()]


# ----------------------------------------------------------------------------------- damage (seeded)


def _flip_bit(data: bytes, layout: Layout, rng: random.Random) -> tuple[bytes, int, int]:
    """One bit flipped inside a middle chunk's compressed data, where zstd does not ignore it."""
    chunk = layout.chunks[rng.randrange(3, len(layout.chunks) - 3)]
    original = zstandard.decompress(data[chunk.data_start : chunk.end])
    while True:
        off, bit = rng.randrange(chunk.data_start, chunk.end), rng.randrange(8)
        damaged = bytearray(data[chunk.data_start : chunk.end])
        damaged[off - chunk.data_start] ^= 1 << bit
        try:
            changed = zstandard.decompress(bytes(damaged)) != original
        except zstandard.ZstdError:
            changed = True
        if changed:  # a few bits of a zstd stream are padding: flipping them changes nothing recorded
            out = bytearray(data)
            out[off] ^= 1 << bit
            return bytes(out), off, off + 1


def _zero_run(data: bytes, layout: Layout, rng: random.Random) -> tuple[bytes, int, int]:
    """A run of zeros over a middle chunk's record header and the start of its data."""
    chunk = layout.chunks[rng.randrange(3, len(layout.chunks) - 3)]
    a = chunk.offset + rng.randrange(0, 8)
    b = a + rng.randrange(64, 512)
    return data[:a] + bytes(b - a) + data[b:], a, b


def _zero_chunk_and_index(data: bytes, layout: Layout, rng: random.Random) -> tuple[bytes, int, int]:
    """A middle chunk and its message index zeroed: only the summary tells what was there."""
    k = rng.randrange(3, len(layout.chunks) - 3)
    a, b = layout.chunks[k].offset, layout.chunks[k + 1].offset
    return data[:a] + bytes(b - a) + data[b:], a, b


def _cut_chunk(data: bytes, layout: Layout, rng: random.Random) -> tuple[bytes, int, int]:
    """Bytes cut out of the middle of a middle chunk's data: the chunk is short, its length wrong."""
    chunk = layout.chunks[rng.randrange(3, len(layout.chunks) - 3)]
    n = chunk.end - chunk.data_start
    a = chunk.data_start + rng.randrange(n // 4, n // 2)
    b = a + rng.randrange(16, n // 4)
    return data[:a] + data[b:], a, b


def _append_garbage(data: bytes, layout: Layout, rng: random.Random) -> tuple[bytes, int, int]:
    return data + rng.randbytes(rng.randrange(100, 3000)), len(data), len(data)


@pytest.mark.parametrize(
    ("damage", "chunks_hit"),
    [(_flip_bit, 1), (_zero_run, 1), (_zero_chunk_and_index, 1), (_cut_chunk, 1), (_append_garbage, 0)],
    ids=["flipped bit", "zeroed run", "zeroed chunk and index", "truncated middle chunk", "garbage appended"],
)
def test_damaged_log_is_reported_and_recovered(
    intact: tuple[bytes, Layout],
    tmp_path: Path,
    damage: Callable[[bytes, Layout, random.Random], tuple[bytes, int, int]],
    chunks_hit: int,
) -> None:
    data, layout = intact
    damaged, a, b = damage(data, layout, random.Random(SEED))
    hit = _touched(layout, a, b)
    assert len(hit) == chunks_hit  # the damage is where the test means it to be
    keep = _untouched(layout, a, b)
    path = tmp_path / "damaged.mcap"
    path.write_bytes(damaged)

    with open_log(path) as r:
        s = r.summary()
        assert not s.closed_cleanly and s.damaged and s.writer_finished
        assert s.damaged_chunks == chunks_hit == r.skipped_chunks
        assert s.chunk_count == len(layout.chunks) - chunks_hit
        lost = [m for c in hit for m in c.messages]
        assert (s.lost_messages, s.lost_messages_bound) == (len(lost), Bound.EXACT)
        per_chunk = [(d.chunks, d.lost_messages, d.messages_bound) for d in s.damage if d.chunks]
        assert per_chunk == [(1, len(c.messages), Bound.EXACT) for c in hit]
        lost_times = [t for _, t, _ in lost]
        lost_s = (max(lost_times) - min(lost_times)) / 1e9 if lost else 0.0
        assert s.lost_s == pytest.approx(lost_s) and s.lost_s_bound == Bound.EXACT
        assert s.message_count == len(keep)
        assert (s.metadata_names, s.attachment_names) == (layout.metadata_names, layout.attachment_names)
        # the reader's own iteration: every message of every undamaged chunk, in log-time order
        assert [(m.topic, m.log_time_ns) for m in r.messages()] == [(t, ns) for t, ns, _ in keep]

    fixed = tmp_path / "fixed.mcap"
    rec = recover_log(path, fixed)
    assert rec.source.lost_messages == len(lost) and rec.source.damaged_chunks == chunks_hit
    assert rec.written.closed_cleanly and rec.written.message_count == len(keep)
    assert sorted(_read_back(fixed)) == sorted(keep)
    with open_log(fixed) as r:
        assert r.closed_cleanly and not r.damage
        assert list(r.metadata()) == list(layout.metadata_names)
        assert [a.name for a in r.attachments()] == list(layout.attachment_names)


def test_intact_log_is_clean_and_recover_copies_it(intact: tuple[bytes, Layout], tmp_path: Path) -> None:
    data, layout = intact
    path = tmp_path / "intact.mcap"
    path.write_bytes(data)
    with open_log(path) as r:
        s = r.summary()
        assert s.closed_cleanly and s.writer_finished and not s.damage and s.lost_messages == 0
        assert s.chunk_count == len(layout.chunks) and s.message_count == len(layout.all_messages)
    rec = recover_log(path, tmp_path / "copy.mcap")
    assert rec.source.closed_cleanly and rec.written.closed_cleanly
    assert _read_back(tmp_path / "copy.mcap") == list(layout.all_messages)


def test_killed_writer_is_not_closed_cleanly_and_recover_keeps_every_complete_chunk(
    intact: tuple[bytes, Layout], tmp_path: Path
) -> None:
    data, layout = intact
    rng = random.Random(SEED)
    cut = layout.chunks[rng.randrange(len(layout.chunks) // 2, len(layout.chunks) - 1)]
    at = rng.randrange(cut.offset + 1, cut.end)  # killed while writing this chunk
    path = tmp_path / "killed.mcap"
    path.write_bytes(data[:at])
    keep = _untouched(layout, at, len(data))
    with open_log(path) as r:
        s = r.summary()
        assert not s.closed_cleanly and not s.writer_finished and not s.damage
        assert s.incomplete_tail_bytes == at - cut.offset
        assert s.recovered_messages == s.message_count == len(keep)
    rec = recover_log(path, tmp_path / "fixed.mcap")
    assert rec.written.closed_cleanly and sorted(_read_back(tmp_path / "fixed.mcap")) == sorted(keep)


def test_killed_writer_and_a_lost_chunk_estimate_the_loss(intact: tuple[bytes, Layout], tmp_path: Path) -> None:
    """No summary and no message index survive: the loss is estimated from the chunks around the gap."""
    data, layout = intact
    rng = random.Random(SEED + 1)
    k = rng.randrange(3, len(layout.chunks) // 2)
    lost_chunk, after = layout.chunks[k], layout.chunks[k + 1]
    damaged = bytearray(data[: layout.chunks[-3].offset])  # killed, then chunk k and its index zeroed
    damaged[lost_chunk.offset : after.offset] = bytes(after.offset - lost_chunk.offset)
    path = tmp_path / "killed_and_zeroed.mcap"
    path.write_bytes(bytes(damaged))
    truth = len(lost_chunk.messages)
    with open_log(path) as r:
        s = r.summary()
        assert not s.writer_finished and s.damaged and s.damaged_chunks == 1
        assert s.lost_messages_bound == Bound.ESTIMATE
        assert abs(s.lost_messages - truth) <= 0.1 * truth
        [d] = s.damage
        assert d.lost_start_ns is not None and d.lost_end_ns is not None
        times = [t for _, t, _ in lost_chunk.messages]
        assert d.lost_start_ns < min(times) and d.lost_end_ns > max(times)  # the gap around what was lost
        assert s.lost_s == pytest.approx((max(times) - min(times)) / 1e9, abs=0.05)
    keep = _untouched(layout, lost_chunk.offset, after.offset)
    keep = [m for m in keep if m in set(_untouched(layout, layout.chunks[-3].offset, len(data)))]
    recover_log(path, tmp_path / "fixed.mcap")
    assert sorted(_read_back(tmp_path / "fixed.mcap")) == sorted(keep)


def test_a_loss_nothing_can_count_is_a_lower_bound(tmp_path: Path) -> None:
    """One message per channel per chunk gives no rate to go by; killed right after a damaged chunk (before
    its index): all that is certain is one message per lost chunk."""
    path = tmp_path / "sparse.mcap"
    _write_log(path, state_hz=1, fps=1, chunk_ns=1_000_000_000)
    data = path.read_bytes()
    layout = _layout(data)
    chunk = layout.chunks[len(layout.chunks) // 2]
    damaged = bytearray(data[: chunk.end])
    damaged[(chunk.data_start + chunk.end) // 2] ^= 0xFF
    path.write_bytes(bytes(damaged))
    with open_log(path) as r:
        s = r.summary()
        [d] = s.damage
        assert (d.what, d.chunks, d.messages_bound, d.lost_messages) == ("chunk", 1, Bound.AT_LEAST, 1)
        assert s.lost_messages_bound == Bound.AT_LEAST and s.lost_messages == 1
        assert len(chunk.messages) >= s.lost_messages  # a true lower bound


def test_nothing_readable_raises_only_when_iterating(intact: tuple[bytes, Layout], tmp_path: Path) -> None:
    data, layout = intact
    first, last = layout.chunks[0], layout.chunks[-1]
    damaged = data[: first.offset] + bytes(last.end - first.offset) + data[last.end :]
    path = tmp_path / "zeroed.mcap"
    path.write_bytes(damaged)
    with open_log(path) as r:
        s = r.summary()  # still describes the file
        assert s.damaged_chunks == len(layout.chunks) and s.message_count == 0
        assert (s.lost_messages, s.lost_messages_bound) == (len(layout.all_messages), Bound.EXACT)
        with pytest.raises(LogError, match=r"zeroed\.mcap: corrupt flight log: no message can be read"):
            list(r.messages())
    # the metadata and the attachment survive: recover writes them
    rec = recover_log(path, tmp_path / "fixed.mcap")
    assert rec.written.message_count == 0 and rec.written.metadata_names == layout.metadata_names


def test_random_damage_never_invents_messages_nor_loses_an_undamaged_chunk(
    intact: tuple[bytes, Layout], tmp_path: Path
) -> None:
    data, layout = intact
    rng = random.Random(SEED + 2)
    path = tmp_path / "fuzz.mcap"
    written = set(layout.all_messages)
    for _ in range(40):
        kind = rng.choice(["flip", "zero", "random", "delete", "insert", "truncate"])
        a = rng.randrange(8, len(data))
        b = min(len(data), a + rng.randrange(1, 4000))
        if kind == "flip":
            b = a + 1
            damaged = data[:a] + bytes([data[a] ^ (1 << rng.randrange(8))]) + data[b:]
        elif kind == "zero":
            damaged = data[:a] + bytes(b - a) + data[b:]
        elif kind == "random":
            damaged = data[:a] + rng.randbytes(b - a) + data[b:]
        elif kind == "delete":
            damaged = data[:a] + data[b:]
        elif kind == "insert":
            b = a + 1
            damaged = data[:a] + rng.randbytes(rng.randrange(1, 500)) + data[a:]
        else:
            b = len(data)
            damaged = data[:a]
        path.write_bytes(damaged)
        with open_log(path) as r:
            got = [(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in r.records()]
            assert not r.closed_cleanly, (kind, a, b)
        assert len(set(got)) == len(got), (kind, a, b)
        assert set(got) <= written, (kind, a, b)
        assert set(_untouched(layout, a, b)) <= set(got), (kind, a, b)
