"""The live view: a flight log's channels served over Foxglove's WebSocket protocol. An edge.

``tellonav slam --foxglove`` (and ``fly``, ``control``) serve on 127.0.0.1 only, with the foxglove-sdk
package: the field's own server, so the protocol stays theirs to keep. :class:`FoxgloveLive` is the
flight log writer's mirror (``FlightLogWriter.set_mirror``): every message the log gets goes out on a raw
channel of the same topic, as the same bytes under the same schema (protobuf FileDescriptorSet or JSON
schema), so nothing is encoded twice. A channel is advertised when its first message is written.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import threading
from collections.abc import Iterator
from typing import Any

from tellonav.cliargs import port
from tellonav.errors import ConfigError
from tellonav.log.writer import ChannelSchema, FlightLogWriter

log = logging.getLogger("tellonav.live")

HOST = "127.0.0.1"  # loopback only: anyone who can reach the port sees the flight
DEFAULT_PORT = 8765  # Foxglove's default


class FoxgloveLive:
    """A Foxglove WebSocket server on 127.0.0.1:``port`` (0: any free port) with one raw channel a topic."""

    def __init__(self, port: int = DEFAULT_PORT, name: str = "tellonav") -> None:
        import foxglove

        self._foxglove = foxglove
        self._context = foxglove.Context()  # its own, so nothing else logged in the process leaks out
        try:
            self._server = foxglove.start_server(name=name, host=HOST, port=port, context=self._context)
        except RuntimeError as e:  # the SDK raises RuntimeError for a port in use
            raise ConfigError(f"--foxglove-port {port}: cannot serve on {HOST}: {e}") from e
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        return int(self._server.port)

    def on_message(self, topic: str, stamp_ns: int, schema: ChannelSchema, data: bytes) -> None:
        """Send one message (already encoded as ``schema`` says) on ``topic``; log time ``stamp_ns``."""
        channel = self._channels.get(topic)
        if channel is None:
            with self._lock:  # the writer's callers are several threads
                channel = self._channels.get(topic)
                if channel is None:
                    fox_schema = self._foxglove.Schema(name=schema.name, encoding=schema.encoding, data=schema.data)
                    channel = self._foxglove.Channel(
                        topic, schema=fox_schema, message_encoding=schema.message_encoding, context=self._context
                    )
                    self._channels[topic] = channel
        channel.log(data, log_time=int(stamp_ns))

    def close(self) -> None:
        self._server.stop()


class _Discard(io.RawIOBase):
    """A stream that drops what it is given: the writer of a live view without a log."""

    def __init__(self) -> None:
        super().__init__()
        self._position = 0  # mcap's writer asks where it is, for its offsets

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        n = len(memoryview(b))
        self._position += n
        return n

    def tell(self) -> int:
        return self._position


def add_foxglove_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--foxglove",
        action="store_true",
        help=f"serve the log's channels live to Foxglove (ws://{HOST}:PORT, Foxglove WebSocket protocol)",
    )
    p.add_argument(
        "--foxglove-port",
        type=port(),
        default=DEFAULT_PORT,
        metavar="PORT",
        help=f"with --foxglove: the port on {HOST} (default {DEFAULT_PORT}; 0: any free port)",
    )


def child_foxglove_arguments(args: argparse.Namespace, offset: int) -> list[str]:
    """``--foxglove --foxglove-port PORT+offset`` for a child process (``fly``: slam on PORT, control on
    PORT+1, one server each), or nothing without ``--foxglove``; any free port stays 0."""
    if not args.foxglove:
        return []
    port_ = args.foxglove_port + offset if args.foxglove_port else 0
    if port_ > 65535:
        raise ConfigError(f"--foxglove-port {args.foxglove_port}: the controller's view needs PORT+{offset} too")
    return ["--foxglove", "--foxglove-port", str(port_)]


def null_writer() -> FlightLogWriter:
    """A flight log writer that keeps nothing (no compression): what ``--foxglove --no-log`` mirrors from."""
    from mcap.writer import CompressionType

    return FlightLogWriter(_Discard(), compression=CompressionType.NONE, name="<no log>")  # type: ignore[arg-type]


@contextlib.contextmanager
def serve_live(writer: FlightLogWriter | None, enabled: bool, port: int, what: str) -> Iterator[None]:
    """With ``enabled``, mirror ``writer`` to a Foxglove server on 127.0.0.1:``port`` while in the block,
    and say where on stderr (``what`` names the process)."""
    if not enabled or writer is None:
        yield
        return
    import sys

    live = FoxgloveLive(port, name=f"tellonav {what}")
    print(f"tellonav {what}: Foxglove live view on ws://{HOST}:{live.port}", file=sys.stderr, flush=True)
    writer.set_mirror(live)
    try:
        yield
    finally:
        writer.set_mirror(None)
        live.close()
