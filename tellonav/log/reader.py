"""MCAP flight-log reader: typed messages in log-time order, a summary, and the damage found.

:class:`FlightLogReader` reads a log from a binary stream, as mcap's own readers do; :func:`open_log`
opens a file for it. The log's bytes are walked and checked before anything is read
(:func:`tellonav.log.damage.survey`, over :mod:`tellonav.log.scan` and :mod:`tellonav.log.records`): a
damaged chunk (bad CRC, cut short, undecompressible, garbage) is skipped and reported as
:class:`~tellonav.log.summary.Damage`, and every good chunk is still read. A log whose writer was killed
is read up to its last complete record (``closed_cleanly=False`` with no damage). ``LogError`` is raised
only for a stream that holds no MCAP log at all or in which nothing can be read. Payloads are decoded by
:mod:`tellonav.log.decode`; :mod:`tellonav.log.recovery` rewrites a damaged log into a clean one.
"""

from __future__ import annotations

import heapq
import mmap
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema

from tellonav.closing import Closing
from tellonav.errors import LogError
from tellonav.h264 import is_keyframe
from tellonav.log.damage import Survey, survey
from tellonav.log.decode import PayloadDecoder, RawStatePacket, command_from_json, state_from_json, transform_from_pose
from tellonav.log.records import MCAP_MAGIC, Buffer, ChunkDamaged, attachment_at, block_messages, one_line
from tellonav.log.summary import RECOVERY_NOTE_KEY, Bound, ChannelInfo, Damage, LogSummary

# Also importable from here, where they were before the reader was split (decode, summary, h264).
__all__ = [
    "MCAP_MAGIC",
    "RECOVERY_NOTE_KEY",
    "Bound",
    "ChannelInfo",
    "Damage",
    "FlightLogReader",
    "LogAttachment",
    "LogMessage",
    "LogSummary",
    "RawStatePacket",
    "command_from_json",
    "is_keyframe",
    "open_log",
    "state_from_json",
    "transform_from_pose",
]


@dataclass(frozen=True)
class LogMessage:
    """One decoded message. Times in ns on the log's clock (log time = publish time = the stamp)."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    schema_name: str
    payload: Any


@dataclass(frozen=True)
class LogAttachment:
    name: str
    media_type: str
    log_time_ns: int
    data: bytes


def _log_bytes(stream: BinaryIO) -> Buffer:
    """The log's bytes: a file at its start is mapped read-only; any other stream is read from where it
    stands to its end."""
    try:
        if stream.tell() == 0:
            return mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError):  # not a file (io.UnsupportedOperation is both), or an empty one
        pass
    return stream.read()


class FlightLogReader(Closing):
    """Reads one flight log from ``stream``, a binary file object (see :func:`_log_bytes`); ``name`` is
    what messages call it (default: the stream's ``name``). Like mcap's readers it leaves the stream open
    unless ``owns_stream`` (as :func:`open_log` does). Use as a context manager (or call :meth:`close`)."""

    def __init__(self, stream: BinaryIO, *, name: str | None = None, owns_stream: bool = False) -> None:
        self.name = name if name is not None else str(getattr(stream, "name", "<stream>"))
        self._stream = stream
        self._owns_stream = owns_stream
        self._buf: Buffer = b""
        try:
            self._buf = _log_bytes(stream)
            magic = bytes(self._buf[: len(MCAP_MAGIC)])
            if magic != MCAP_MAGIC:
                what = "empty file" if not magic else "no MCAP magic at its start"
                raise LogError(f"{self.name}: not an MCAP flight log ({what})")
            self._survey: Survey = survey(self._buf, self.name)
        except OSError as e:
            self.close()
            raise LogError(f"{self.name}: cannot read the flight log: {e}") from e
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if isinstance(self._buf, mmap.mmap):
            self._buf.close()
        if self._owns_stream:
            self._stream.close()

    @property
    def closed_cleanly(self) -> bool:
        """Its writer finished it and nothing in it is damaged."""
        return self._survey.summary.closed_cleanly

    @property
    def damage(self) -> tuple[Damage, ...]:
        """What cannot be read (empty for an intact log, also for one whose writer was killed)."""
        return self._survey.summary.damage

    @property
    def skipped_chunks(self) -> int:
        """Chunks that fail their checks: :meth:`messages` skips them."""
        return self._survey.summary.damaged_chunks

    # -------------------------------------------------------------------------- messages

    def messages(
        self,
        topics: Iterable[str] | str | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[LogMessage]:
        """Decoded messages of every readable chunk in log-time order (damaged chunks are skipped, see
        :attr:`damage`); ``topics`` filters, ``[start_ns, end_ns)`` bounds log time. Raises ``LogError``
        if the log has chunks and every one of them is damaged."""
        sv = self._survey
        if not sv.blocks and sv.summary.damaged_chunks:
            first = next(d for d in sv.summary.damage if d.chunks)
            raise LogError(
                f"{self.name}: corrupt flight log: no message can be read; all {sv.summary.damaged_chunks} "
                f"chunks are damaged (first at byte {first.offset}: {first.reason})"
            )
        decoder = PayloadDecoder()
        for schema, channel, message in self.records(topics, start_ns, end_ns):
            try:
                payload = decoder.decode(schema, channel, message)
            except (McapError, ValueError, KeyError, TypeError, struct.error) as e:
                raise LogError(f"{self.name}: cannot decode a {channel.topic} message: {one_line(e)}") from e
            yield LogMessage(
                topic=channel.topic,
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                schema_name=schema.name if schema is not None else "",
                payload=payload,
            )

    def __iter__(self) -> Iterator[LogMessage]:
        return self.messages()

    def records(
        self,
        topics: Iterable[str] | str | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """The undecoded mcap records of :meth:`messages` (nothing, rather than an error, when every chunk
        is damaged), with the schema (``None``: lost or never given) and channel of each. Merged into
        log-time order (file order among equal stamps): blocks in order of their first message, each
        message held back until no later block can hold an earlier one."""
        sv = self._survey
        wanted = [topics] if isinstance(topics, str) else (list(topics) if topics is not None else None)
        ids = frozenset(cid for cid, ch in sv.channels.items() if wanted is None or ch.topic in wanted)
        blocks = sorted(
            (
                b
                for b in sv.blocks
                if not ids.isdisjoint(b.stats)
                and (start_ns is None or b.end_ns >= start_ns)
                and (end_ns is None or b.start_ns < end_ns)
            ),
            key=lambda b: (b.start_ns, b.offset),
        )
        heap: list[tuple[int, int, int, Message]] = []
        for block in blocks:
            while heap and heap[0][0] < block.start_ns:
                yield self._resolve(heapq.heappop(heap)[3])
            try:
                for i, m in enumerate(block_messages(self._buf, block, ids)):
                    if (start_ns is None or m.log_time >= start_ns) and (end_ns is None or m.log_time < end_ns):
                        heapq.heappush(heap, (m.log_time, block.offset, i, m))
            except ChunkDamaged as e:
                raise LogError(f"{self.name}: the chunk at byte {block.offset} changed while being read: {e}") from e
        while heap:
            yield self._resolve(heapq.heappop(heap)[3])

    def _resolve(self, m: Message) -> tuple[Schema | None, Channel, Message]:
        channel = self._survey.channels[m.channel_id]
        return self._survey.schemas.get(channel.schema_id) if channel.schema_id else None, channel, m

    # -------------------------------------------------------------------------- definitions, metadata etc.

    def channel_definitions(self) -> list[tuple[Channel, Schema | None]]:
        """Every channel the log can still define (stand-ins for those lost with a damaged chunk, see
        :attr:`LogSummary.orphaned_messages`), by id, with its schema."""
        sv = self._survey
        return [(ch, sv.schemas.get(ch.schema_id) if ch.schema_id else None) for _, ch in sorted(sv.channels.items())]

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the ``tellonav.run`` record says what produced the log)."""
        return {m.name: dict(m.metadata) for m in self._survey.metadata}

    def metadata_records(self) -> tuple[Metadata, ...]:
        """The metadata records themselves, in file order (two may share a name)."""
        return self._survey.metadata

    def attachments(self) -> list[LogAttachment]:
        return [LogAttachment(a.name, a.media_type, a.log_time, bytes(a.data)) for a in self.attachment_records()]

    def attachment_records(self) -> list[Attachment]:
        """The readable attachment records, in file order."""
        return [attachment_at(self._buf, pos) for pos in self._survey.attachments]

    def summary(self) -> LogSummary:
        return self._survey.summary


def open_log(path: str | Path) -> FlightLogReader:
    """Open a flight log file for reading (clean, left behind by a killed writer, or damaged)."""
    path = Path(path)
    try:
        stream = open(path, "rb")  # noqa: SIM115 - owned by the reader, closed in its close()
    except OSError as e:
        raise LogError(f"{path}: cannot open the flight log: {e}") from e
    return FlightLogReader(stream, name=str(path), owns_stream=True)
