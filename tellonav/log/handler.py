"""The program's own log lines in its flight log: a ``logging.Handler`` writing ``foxglove.Log`` on ``/log``.

An edge: it reads the monotonic clock, so a line sits on the log's time axis beside the messages it
explains (their stamps are that clock's too).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator

from tellonav.log import topics
from tellonav.log.scene import log_message
from tellonav.log.writer import FlightLogWriter


class FlightLogHandler(logging.Handler):
    """Writes each record at ``level`` or above to ``writer`` as ``foxglove.Log`` (levels mapped; the
    logger's name, the file and line it was logged at; an exception's traceback after the message)."""

    def __init__(
        self, writer: FlightLogWriter, level: int = logging.INFO, clock: Callable[[], int] = time.monotonic_ns
    ) -> None:
        super().__init__(level)
        self._writer = writer
        self._clock = clock
        self._inside = threading.local()
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        # a line logged while writing one (by the writer's mirror, say) would recurse: drop it
        if getattr(self._inside, "active", False) or self._writer.closed:
            return
        self._inside.active = True
        try:
            stamp = self._clock()
            message = log_message(
                stamp, record.levelno, self.format(record), record.name, record.pathname, record.lineno
            )
            self._writer.write_proto(topics.LOG, stamp, message)
        except Exception:  # logging must not raise into the code that logged
            self.handleError(record)
        finally:
            self._inside.active = False


@contextlib.contextmanager
def logging_to(writer: FlightLogWriter | None, logger: logging.Logger | None = None) -> Iterator[None]:
    """Within the block, the records of ``logger`` (the root logger: every line) also go to ``writer``."""
    if writer is None:
        yield
        return
    target = logger if logger is not None else logging.getLogger()
    handler = FlightLogHandler(writer)
    target.addHandler(handler)
    try:
        yield
    finally:
        target.removeHandler(handler)
