"""Zenoh sessions for tellonav's processes, on loopback only.

The SLAM service listens (default ``tcp/127.0.0.1:7447``); the controller and any viewer connect to
it. Multicast scouting is off (it would send to a multicast group, i.e. off this machine) and so is
gossip (with two peers there is nothing to gossip; for more, connect them all to the one listener).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from tellonav.errors import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class BusConfig:
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    lease_ms: int = 1000  # how soon a frozen peer's liveliness token disappears

    def __post_init__(self) -> None:
        for endpoint in (*self.listen, *self.connect):
            if not endpoint.startswith(("tcp/", "udp/", "unixsock-stream/")):
                raise ConfigError(f"zenoh endpoint {endpoint!r}: expected tcp/HOST:PORT")


def topic(drone: str, leaf: str) -> str:
    """Key expression ``tellonav/<drone>/<leaf>``; drone names are single path segments."""
    if not drone or "/" in drone or "*" in drone:
        raise ConfigError(f"drone name {drone!r}: must be one non-empty key segment (no '/' or '*')")
    return f"tellonav/{drone}/{leaf}"


def open_session(config: BusConfig):  # -> zenoh.Session
    """Open a peer session from ``config``. Use it in a ``with`` block."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("transport/link/tx/lease", str(int(config.lease_ms)))
    try:
        return zenoh.open(c)
    except Exception as e:  # zenoh raises its own ZError for a port in use or a bad endpoint
        raise ConfigError(
            f"cannot open zenoh session (listen={list(config.listen)}, connect={list(config.connect)}): {e}"
        ) from e
