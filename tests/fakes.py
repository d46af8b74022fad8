"""Loopback fakes playing a Tello for the driver tests (imported by the test_tello_* files).

Everything binds 127.0.0.x only. A FakeDrone answers commands from a script: each reply can be delayed,
doubled or lost, and it can stream state packets to a client's state port.
"""

from __future__ import annotations

import contextlib
import heapq
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from tellonav.messages import AccessUnit, CommandRecord, LinkObserver, TelloState
from tellonav.tello.udp import datagrams

REAL_STATE_20 = (
    b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:3;roll:-1;yaw:0;vgx:0;vgy:0;vgz:0;templ:50;temph:54;tof:10;h:0;"
    b"bat:51;baro:147.94;time:0;agx:54.00;agy:28.00;agz:-1004.00;\r\n"
)
REAL_STATE_13 = (
    b"pitch:3;roll:-1;yaw:0;vgx:0;vgy:0;vgz:0;templ:50;temph:54;tof:10;h:0;bat:51;baro:147.94;time:0;"
    b"agx:54.00;agy:28.00;agz:-1004.00;\r\n"
)

DEFAULT_VALUES = {
    "battery?": "87",
    "height?": "15dm",
    "tof?": "801mm",
    "speed?": "100.0",
    "time?": "11s",
    "temp?": "58~62C",
    "baro?": "147.94",
    "sdk?": "20",
    "sn?": "0TQZH77ED00XYZ",
    "wifi?": "90",
    "attitude?": "pitch:3;roll:-1;yaw:45;",
}


class Recorder(LinkObserver):
    """A link observer that keeps what it hears, in order and thread-safe: ``commands``, ``states``
    (stamp, raw packet, parsed state or None) and ``units`` (reassembled H.264)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.commands: list[CommandRecord] = []
        self.states: list[tuple[int, bytes, TelloState | None]] = []
        self.units: list[AccessUnit] = []

    def on_command(self, record: CommandRecord) -> None:
        with self.lock:
            self.commands.append(record)

    def on_state(self, stamp_ns: int, raw: bytes, state: TelloState | None) -> None:
        with self.lock:
            self.states.append((stamp_ns, raw, state))

    def on_access_unit(self, unit: AccessUnit) -> None:
        with self.lock:
            self.units.append(unit)


@dataclass(frozen=True)
class Reply:
    text: str
    delay_s: float = 0.0


# A script maps (command, how many times this exact command arrived so far, 1-based) to the replies.
Script = Callable[[str, int], list[Reply]]


def default_script(values: dict[str, str] | None = None) -> Script:
    table = {**DEFAULT_VALUES, **(values or {})}

    def script(command: str, n: int) -> list[Reply]:
        if command.startswith("rc "):
            return []  # the Tello never answers rc
        if command.endswith("?"):
            return [Reply(table.get(command, f"unknown command: {command}"))]
        return [Reply("ok")]

    return script


class FakeDrone:
    """A scripted Tello on ``ip``: command socket on ``cmd_port`` (0: any free port)."""

    def __init__(self, ip: str = "127.0.0.1", cmd_port: int = 0, script: Script | None = None) -> None:
        self.ip = ip
        self.script = script or default_script()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((ip, cmd_port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.received: list[tuple[float, str]] = []  # (monotonic s, command)
        self.client: tuple[str, int] | None = None
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._pending: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._seq = 0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._rx, daemon=True), threading.Thread(target=self._tx, daemon=True)]
        self._state_thread: threading.Thread | None = None
        for t in self._threads:
            t.start()

    def commands(self, prefix: str = "") -> list[str]:
        with self._lock:
            return [c for _, c in self.received if c.startswith(prefix)]

    def count(self, command: str) -> int:
        return sum(1 for c in self.commands() if c == command)

    def send_raw(self, data: bytes, addr: tuple[str, int], delay_s: float = 0.0) -> None:
        with self._lock:
            self._seq += 1
            heapq.heappush(self._pending, (time.monotonic() + delay_s, self._seq, data, addr))

    def stream_state(self, to_addr: tuple[str, int], packet: bytes = REAL_STATE_20, rate_hz: float = 50.0) -> None:
        """Send ``packet`` to ``to_addr`` at ``rate_hz`` from a socket on the drone's IP (as a Tello does)."""

        def run() -> None:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind((self.ip, 0))
                while not self._stop.is_set():
                    s.sendto(packet, to_addr)
                    self._stop.wait(1.0 / rate_hz)

        self._state_thread = threading.Thread(target=run, daemon=True)
        self._state_thread.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        if self._state_thread is not None:
            self._state_thread.join(timeout=2)
        self.sock.close()

    def __enter__(self) -> FakeDrone:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _rx(self) -> None:
        with contextlib.suppress(OSError):  # the socket closed
            for data, addr in datagrams(self.sock, self._stop, 2048):
                command = data.decode("ascii", errors="replace").strip()
                with self._lock:
                    self.received.append((time.monotonic(), command))
                    self._counts[command] = n = self._counts.get(command, 0) + 1
                    self.client = addr
                for r in self.script(command, n):
                    self.send_raw(r.text.encode(), addr, r.delay_s)

    def _tx(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                due = self._pending[0] if self._pending and self._pending[0][0] <= time.monotonic() else None
                if due is not None:
                    heapq.heappop(self._pending)
            if due is None:
                time.sleep(0.002)
                continue
            try:
                self.sock.sendto(due[2], due[3])
            except OSError:
                return
