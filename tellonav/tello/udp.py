"""Small UDP helpers shared by the driver's sockets and receive threads (the edge layer)."""

from __future__ import annotations

import ipaddress
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import TypeVar

from tellonav.errors import ConfigError

AUTO = "auto"
T = TypeVar("T")


def parse_ipv4(text: str, what: str) -> str:
    """``text`` as a dotted IPv4 address, or ConfigError naming ``what`` (no name lookups)."""
    try:
        return str(ipaddress.IPv4Address(text.strip()))
    except ValueError:
        raise ConfigError(f"{what}: {text!r} is not an IPv4 address (like 127.0.0.1 or 192.168.10.1)") from None


def resolve_local_ip(local_ip: str, drone_ip: str) -> str:
    """Where to bind for a drone at ``drone_ip``: ``local_ip`` itself unless it is ``auto``; then the
    drone's own address for a loopback drone (so drones on 127.0.0.2 and 127.0.0.3 each get their own
    state and video ports), else the address of the interface that routes to the drone.

    The route is asked of the kernel by ``connect()`` on a UDP socket, which sends nothing."""
    drone = parse_ipv4(drone_ip, "drone address")
    if local_ip != AUTO:
        return local_ip if local_ip == "0.0.0.0" else parse_ipv4(local_ip, "local address")
    if ipaddress.IPv4Address(drone).is_loopback:
        return drone
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((drone, 8889))
            return str(probe.getsockname()[0])
        except OSError as e:
            raise ConfigError(f"no route to the drone at {drone}: {e.strerror or e} (join the Tello's Wi-Fi)") from e


def datagrams(sock: socket.socket, stop: threading.Event, size: int) -> Iterator[tuple[bytes, tuple[str, int]]]:
    """Each (datagram, sender) ``sock`` receives until ``stop`` is set: the socket's timeout only lets the
    loop look at ``stop`` again. An OSError (the socket failed or was closed) leaves to the caller."""
    while not stop.is_set():
        try:
            data, addr = sock.recvfrom(size)
        except TimeoutError:
            continue
        yield data, addr


def wait_newer(
    cond: threading.Condition, latest: Callable[[], T | None], newer: Callable[[T], bool], timeout_s: float,
    check: Callable[[], None], poll_s: float = 0.1,
) -> T | None:
    """With ``cond`` held: ``latest()`` once it is ``newer`` (a receive thread notifies ``cond``), or None
    after ``timeout_s``; ``check()`` (which raises the thread's failure) runs at least every ``poll_s``."""
    deadline = time.monotonic() + timeout_s
    while (value := latest()) is None or not newer(value):
        check()
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        cond.wait(min(left, poll_s))
    return value


def bind_udp(local_addr: tuple[str, int], what: str) -> socket.socket:
    """A UDP socket bound to ``local_addr``; a bind failure becomes a ConfigError naming the port."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(local_addr)
    except OSError as e:
        sock.close()
        raise ConfigError(f"cannot bind the {what} socket to {local_addr[0]}:{local_addr[1]}: {e}") from e
    return sock
