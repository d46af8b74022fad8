"""The flight log: everything the drone link carried, written as MCAP as it happens, read back typed.

``FlightLogWriter`` is a ``LinkObserver``; ``open_log`` / ``FlightLogReader`` read a log (also one whose
writer was killed); ``recover`` rewrites such a log into a clean one. Topic names are in ``topics``.
"""

from tellonav.log.reader import (
    ChannelInfo,
    FlightLogReader,
    LogAttachment,
    LogMessage,
    LogSummary,
    RawStatePacket,
    open_log,
    recover,
)
from tellonav.log.writer import FlightLogWriter

__all__ = [
    "ChannelInfo",
    "FlightLogReader",
    "FlightLogWriter",
    "LogAttachment",
    "LogMessage",
    "LogSummary",
    "RawStatePacket",
    "open_log",
    "recover",
]
