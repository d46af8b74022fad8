"""Small UDP helpers shared by the driver's sockets (the edge layer)."""

from __future__ import annotations

import socket

from tellonav.errors import ConfigError


def bind_udp(local_addr: tuple[str, int], what: str) -> socket.socket:
    """A UDP socket bound to ``local_addr``; a bind failure becomes a ConfigError naming the port."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(local_addr)
    except OSError as e:
        sock.close()
        raise ConfigError(f"cannot bind the {what} socket to {local_addr[0]}:{local_addr[1]}: {e}") from e
    return sock
