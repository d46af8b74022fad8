"""MCAP flight-log writer: a thread-safe ``LinkObserver`` that writes what the link carries as it goes.

Log time and publish time of every message are the ``stamp_ns`` it came with (the driver's monotonic
clock, or simulated time); the writer itself reads no clock. Chunks are closed after about
``chunk_duration_ns`` of log time or ``chunk_size`` bytes, whichever comes first, and the stream is
flushed after each chunk: a process killed mid-flight leaves a file whose completed chunks
``tellonav.log.reader`` can still read and ``recover`` can close.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Protocol

from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message as ProtoMessage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from tellonav.closing import Closing
from tellonav.errors import LogError
from tellonav.geometry import Transform
from tellonav.jsonwire import fields
from tellonav.log import topics
from tellonav.messages import AccessUnit, CommandRecord, GroundTruth, LinkObserver, TelloState, state_to_dict

LIBRARY = "tellonav-flightlog/1"
# mcap must never close a chunk on its own: we close chunks (and flush) ourselves.
_NEVER = 1 << 62


def stamp_to_timestamp(stamp_ns: int) -> Timestamp:
    """Protobuf Timestamp of an integer nanosecond stamp (seconds + nanos, exact)."""
    seconds, nanos = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(seconds=seconds, nanos=nanos)


def pose_message(transform: Transform) -> Pose:
    """Foxglove Pose (position in metres, unit quaternion x y z w) of ``transform``."""
    q = transform.quat_xyzw()
    t = transform.t
    return Pose(
        position=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )


def frame_transform(stamp_ns: int, parent: str, child: str, parent_T_child: Transform) -> FrameTransform:
    """``foxglove.FrameTransform`` ``parent_T_child`` (the pose of ``child`` in ``parent``)."""
    pose = pose_message(parent_T_child)
    return FrameTransform(
        timestamp=stamp_to_timestamp(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=pose.position,
        rotation=pose.orientation,
    )


def state_to_json(state: TelloState) -> dict[str, Any]:
    return state_to_dict(state)


def command_to_json(record: CommandRecord) -> dict[str, Any]:
    return fields(record, "command sent_ns reply reply_ns outcome attempt")


@dataclasses.dataclass(frozen=True)
class ChannelSchema:
    """How a channel's messages are encoded: the schema (name, encoding, bytes) and the message encoding."""

    name: str
    encoding: str  # mcap's SchemaEncoding: "protobuf" (a FileDescriptorSet) or "jsonschema"
    data: bytes
    message_encoding: str  # "protobuf" or "json"


def proto_channel_schema(message_type: type[ProtoMessage]) -> ChannelSchema:
    """A protobuf type's schema: its full name and FileDescriptorSet (what Foxglove decodes it with)."""
    fds = build_file_descriptor_set(message_type).SerializeToString()
    return ChannelSchema(message_type.DESCRIPTOR.full_name, SchemaEncoding.Protobuf, fds, MessageEncoding.Protobuf)


def json_channel_schema(schema_name: str, json_schema: Mapping[str, Any]) -> ChannelSchema:
    return ChannelSchema(schema_name, SchemaEncoding.JSONSchema, json.dumps(json_schema).encode(), MessageEncoding.JSON)


class Mirror(Protocol):
    """Receives every message the writer writes, as the same encoded bytes (e.g. a live Foxglove server)."""

    def on_message(self, topic: str, stamp_ns: int, schema: ChannelSchema, data: bytes) -> None: ...


@dataclasses.dataclass(frozen=True)
class _Channel:
    channel_id: int
    schema_name: str


class FlightLogWriter(LinkObserver, Closing):
    """Writes one MCAP flight log to ``stream`` (which it does not close unless opened by :meth:`open`).

    Thread-safe: one lock serialises every write, so the driver's threads may call the ``on_*``
    methods concurrently. Errors (disk full, writing after close) raise ``LogError``.
    """

    def __init__(
        self,
        stream: BinaryIO,
        *,
        chunk_size: int = 512 * 1024,
        chunk_duration_ns: int = 1_000_000_000,
        compression: CompressionType = CompressionType.ZSTD,
        profile: str = "",
        name: str = "<stream>",
    ) -> None:
        if chunk_size <= 0 or chunk_duration_ns <= 0:
            raise LogError("chunk_size and chunk_duration_ns must be positive")
        self._stream = stream
        self._owns_stream = False
        self._name = name
        self._chunk_size = chunk_size
        self._chunk_duration_ns = chunk_duration_ns
        self._lock = threading.Lock()
        self._closed = False
        self._schemas: dict[str, int] = {}
        self._proto_schemas: dict[type[ProtoMessage], ChannelSchema] = {}
        self._mirror: Mirror | None = None
        self._mirror_queue: list[tuple[str, int, ChannelSchema, bytes]] = []
        self._channels: dict[str, _Channel] = {}
        self._chunk_bytes = 0
        self._chunk_first_ns: int | None = None
        self._chunk_last_ns = 0
        self._chunk_messages = 0
        self._messages_written = 0
        self._messages_flushed = 0
        self._mcap = McapWriter(
            stream,
            chunk_size=_NEVER,
            compression=compression,
            use_chunking=True,
            enable_crcs=True,
            enable_data_crcs=True,  # so a flipped bit outside the chunks (metadata, headers) is found too
        )
        with self._guard():
            self._mcap.start(profile=profile, library=LIBRARY)
            self._stream.flush()

    @classmethod
    def open(cls, path: str | Path, **kwargs: Any) -> FlightLogWriter:
        """Create (truncate) ``path`` and write a log there; the parent folder is created if missing."""
        path = Path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            stream = open(path, "wb")  # noqa: SIM115 - owned by the writer, closed in close()
        except OSError as e:
            raise LogError(f"{path}: cannot create the log: {e}") from e
        try:
            writer = cls(stream, name=str(path), **kwargs)
        except BaseException:
            stream.close()
            raise
        writer._owns_stream = True
        return writer

    # ----------------------------------------------------------------- context / lifecycle

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def messages_written(self) -> int:
        """Messages handed to the writer so far."""
        return self._messages_written

    @property
    def messages_flushed(self) -> int:
        """Messages in completed chunks already flushed to the stream (what survives a SIGKILL)."""
        return self._messages_flushed

    def set_mirror(self, mirror: Mirror | None) -> None:
        """Hand every message written from now on to ``mirror`` too (after the write, in the writer's
        caller's thread), so a live view sends the bytes the log holds: encoded once."""
        with self._lock:
            self._mirror = mirror

    def flush(self) -> None:
        """Close the chunk in progress (if any) and flush the stream. A live recorder calls this about
        once a second so a quiet link does not keep its last messages in memory."""
        with self._lock:
            self._check_open()
            self._flush_chunk()

    def close(self) -> None:
        """Write the summary and footer (the file is then "closed cleanly"). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                with self._guard():
                    self._mcap.finish()
                    self._messages_flushed = self._messages_written
                    self._stream.flush()
            finally:
                if self._owns_stream:
                    self._stream.close()

    # ----------------------------------------------------------------- LinkObserver

    def on_access_unit(self, unit: AccessUnit) -> None:
        """``/tello/video``: the Annex-B access unit exactly as it arrived, as foxglove.CompressedVideo."""
        message = CompressedVideo(
            timestamp=stamp_to_timestamp(unit.stamp_ns), frame_id="cam", data=bytes(unit.data), format="h264"
        )
        self.write_proto(topics.VIDEO, unit.stamp_ns, message)

    def on_state(self, stamp_ns: int, raw: bytes, state: TelloState | None) -> None:
        """``/tello/state_raw`` always (bytes kept 1:1 as latin-1 text); ``/tello/state`` when parsed."""
        with self._writing():
            raw_payload = {"text": bytes(raw).decode("latin-1"), "parsed": state is not None}
            self._write_json_locked(
                topics.STATE_RAW, stamp_ns, raw_payload, topics.STATE_RAW_SCHEMA_NAME, topics.STATE_RAW_JSON_SCHEMA
            )
            if state is not None:
                self._write_json_locked(
                    topics.STATE, stamp_ns, state_to_json(state), topics.STATE_SCHEMA_NAME, topics.STATE_JSON_SCHEMA
                )

    def on_command(self, record: CommandRecord) -> None:
        """``/tello/commands``; log time = when the command was sent."""
        self.write_json(
            topics.COMMANDS,
            record.sent_ns,
            command_to_json(record),
            topics.COMMAND_SCHEMA_NAME,
            topics.COMMAND_JSON_SCHEMA,
        )

    def on_ground_truth(self, truth: GroundTruth) -> None:
        """``/sim/ground_truth`` (PoseInFrame, frame "world", pose = world_T_body) and ``/tf`` world->body."""
        with self._writing():
            self._write_pose_locked(topics.GROUND_TRUTH, truth.stamp_ns, "world", truth.world_T_body)
            self._write_transform_locked(topics.TF, truth.stamp_ns, "world", "body", truth.world_T_body)

    # ----------------------------------------------------------------- generic writers

    def write_json(
        self, topic: str, stamp_ns: int, payload: Mapping[str, Any], schema_name: str, json_schema: Mapping[str, Any]
    ) -> None:
        """One JSON message on ``topic`` (schema ``json_schema``, registered once per ``schema_name``)."""
        with self._writing():
            self._write_json_locked(topic, stamp_ns, payload, schema_name, json_schema)

    def write_json_bytes(
        self, topic: str, stamp_ns: int, data: bytes, schema_name: str, json_schema: Mapping[str, Any]
    ) -> None:
        """Like :meth:`write_json`, for a message already encoded as UTF-8 JSON (what was published)."""
        with self._writing():
            self._write_encoded_locked(topic, stamp_ns, json_channel_schema(schema_name, json_schema), bytes(data))

    def write_proto(self, topic: str, stamp_ns: int, message: ProtoMessage) -> None:
        """One protobuf message on ``topic``; the schema is the message type's FileDescriptorSet."""
        with self._writing():
            self._write_proto_locked(topic, stamp_ns, message)

    def write_pose(self, topic: str, stamp_ns: int, frame_id: str, transform: Transform) -> None:
        """foxglove.PoseInFrame: ``transform`` is ``frame_id_T_<thing>`` (e.g. world_T_body)."""
        with self._writing():
            self._write_pose_locked(topic, stamp_ns, frame_id, transform)

    def write_transform(
        self, topic: str, stamp_ns: int, parent_frame_id: str, child_frame_id: str, parent_T_child: Transform
    ) -> None:
        """foxglove.FrameTransform ``parent_T_child`` (e.g. on ``/tf``)."""
        with self._writing():
            self._write_transform_locked(topic, stamp_ns, parent_frame_id, child_frame_id, parent_T_child)

    def write_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record (string key/values)."""
        with self._lock:
            self._check_open()
            with self._guard():
                self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})
                self._stream.flush()

    def write_run_info(
        self,
        *,
        course: str | None = None,
        camera: str | None = None,
        seed: int | None = None,
        command_line: str | None = None,
        **extra: str,
    ) -> None:
        """The ``tellonav.run`` metadata record: what produced this log (values given as strings)."""
        data = {k: str(v) for k, v in extra.items()}
        for key, value in (("course", course), ("camera", camera), ("seed", seed), ("command_line", command_line)):
            if value is not None:
                data[key] = str(value)
        self.write_metadata(topics.RUN_METADATA_NAME, data)

    def attach(
        self, name: str, data: bytes, *, media_type: str = "application/octet-stream", stamp_ns: int = 0
    ) -> None:
        """An MCAP attachment (a config file, a calibration ...)."""
        with self._lock:
            self._check_open()
            with self._guard():
                self._mcap.add_attachment(
                    create_time=stamp_ns, log_time=stamp_ns, name=name, media_type=media_type, data=bytes(data)
                )
                self._stream.flush()

    def attach_file(self, path: str | Path, *, name: str | None = None, stamp_ns: int = 0) -> None:
        """Attach a file's bytes; YAML files get media type ``application/yaml``."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as e:
            raise LogError(f"{path}: cannot attach: {e}") from e
        media_type = "application/yaml" if path.suffix in (".yaml", ".yml") else "application/octet-stream"
        self.attach(name or path.name, data, media_type=media_type, stamp_ns=stamp_ns)

    # ----------------------------------------------------------------- internals (lock held)

    def _guard(self) -> _OsErrorAsLogError:
        return _OsErrorAsLogError(self._name)

    @contextlib.contextmanager
    def _writing(self) -> Iterator[None]:
        """Hold the lock to write messages; then hand what was written to the mirror, outside the lock
        (a mirror that logs, or whose library logs, must not find the writer locked by its own thread)."""
        with self._lock:
            self._check_open()
            try:
                yield
            finally:
                queued, self._mirror_queue = self._mirror_queue, []
        mirror = self._mirror
        if mirror is not None:
            for topic, stamp_ns, schema, data in queued:
                mirror.on_message(topic, stamp_ns, schema, data)

    def _check_open(self) -> None:
        if self._closed:
            raise LogError(f"{self._name}: the flight log is already closed")

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = schema_id
        return schema_id

    def _channel_id(self, topic: str, schema_name: str, encoding: str, schema_id: int) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            channel_id = self._mcap.register_channel(topic=topic, message_encoding=encoding, schema_id=schema_id)
            channel = _Channel(channel_id, schema_name)
            self._channels[topic] = channel
        elif channel.schema_name != schema_name:
            raise LogError(f"{self._name}: topic {topic} carries {channel.schema_name}, not {schema_name}")
        return channel.channel_id

    def _write_json_locked(
        self, topic: str, stamp_ns: int, payload: Mapping[str, Any], schema_name: str, json_schema: Mapping[str, Any]
    ) -> None:
        try:
            data = json.dumps(payload, separators=(",", ":")).encode()
        except (TypeError, ValueError) as e:
            raise LogError(f"{self._name}: {topic}: payload is not JSON-serialisable: {e}") from e
        self._write_encoded_locked(topic, stamp_ns, json_channel_schema(schema_name, json_schema), data)

    def _write_proto_locked(self, topic: str, stamp_ns: int, message: ProtoMessage) -> None:
        schema = self._proto_schemas.get(type(message))
        if schema is None:
            schema = self._proto_schemas[type(message)] = proto_channel_schema(type(message))
        self._write_encoded_locked(topic, stamp_ns, schema, message.SerializeToString())

    def _write_encoded_locked(self, topic: str, stamp_ns: int, schema: ChannelSchema, data: bytes) -> None:
        """The one way a message goes in: registered, added, and queued for the mirror."""
        with self._guard():
            schema_id = self._schema_id(schema.name, schema.encoding, schema.data)
            channel_id = self._channel_id(topic, schema.name, schema.message_encoding, schema_id)
            self._add(channel_id, stamp_ns, data)
        if self._mirror is not None:
            self._mirror_queue.append((topic, int(stamp_ns), schema, data))

    def _write_pose_locked(self, topic: str, stamp_ns: int, frame_id: str, transform: Transform) -> None:
        message = PoseInFrame(timestamp=stamp_to_timestamp(stamp_ns), frame_id=frame_id, pose=pose_message(transform))
        self._write_proto_locked(topic, stamp_ns, message)

    def _write_transform_locked(
        self, topic: str, stamp_ns: int, parent: str, child: str, parent_T_child: Transform
    ) -> None:
        self._write_proto_locked(topic, stamp_ns, frame_transform(stamp_ns, parent, child, parent_T_child))

    def _add(self, channel_id: int, stamp_ns: int, data: bytes) -> None:
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            raise LogError(f"{self._name}: negative stamp_ns {stamp_ns}")
        # Decide before adding, so a chunk never spans more than chunk_duration_ns of log time.
        if self._chunk_first_ns is not None and (
            stamp_ns - self._chunk_first_ns >= self._chunk_duration_ns
            or self._chunk_last_ns - self._chunk_first_ns >= self._chunk_duration_ns
        ):
            self._flush_chunk()
        self._mcap.add_message(channel_id=channel_id, log_time=stamp_ns, data=data, publish_time=stamp_ns)
        self._messages_written += 1
        self._chunk_messages += 1
        self._chunk_bytes += len(data)
        if self._chunk_first_ns is None:
            self._chunk_first_ns = stamp_ns
        self._chunk_last_ns = max(self._chunk_last_ns, stamp_ns)
        if self._chunk_bytes >= self._chunk_size:
            self._flush_chunk()

    def _flush_chunk(self) -> None:
        with self._guard():
            self._mcap.flush()  # finalises the chunk (if it holds messages) and flushes the stream
        self._messages_flushed += self._chunk_messages
        self._chunk_messages = 0
        self._chunk_bytes = 0
        self._chunk_first_ns = None
        self._chunk_last_ns = 0


class _OsErrorAsLogError:
    """Context manager: an OSError while writing becomes a LogError naming the log."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __enter__(self) -> None:
        return None

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc is not None and isinstance(exc, OSError | ValueError) and not isinstance(exc, LogError):
            raise LogError(f"{self._name}: cannot write the flight log: {exc}") from exc
