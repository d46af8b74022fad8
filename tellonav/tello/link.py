"""``Tello``: one drone's whole link (commands, rc, state, video), SI at the API.

Identical against a real Tello and the simulator. Several drones on one machine work when each
``TelloConfig`` has its own drone address (127.0.0.2, 127.0.0.3 ...) and its own local ports (or local
IPs): every port is configurable. The real Tello's address, 192.168.10.1, is only a default that a user
chooses by not overriding it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from tellonav.closing import Closing
from tellonav.errors import CommandRejected, ConfigError, TelloTimeout
from tellonav.messages import LinkObserver, TelloState
from tellonav.tello import protocol
from tellonav.tello.commands import (
    DEFAULT_COMMAND_TIMEOUT_S,
    DEFAULT_QUERY_TIMEOUT_S,
    DEFAULT_RETRIES,
    CommandChannel,
)
from tellonav.tello.rc import RcSender
from tellonav.tello.state import StateReceiver
from tellonav.tello.udp import resolve_local_ip
from tellonav.tello.verify import verified_action
from tellonav.tello.video import VideoReceiver


@dataclass(frozen=True)
class TelloConfig:
    """Addresses, ports and timing of one drone link. Ports are UDP; times in seconds."""

    drone_ip: str = "192.168.10.1"  # the real Tello's access point; use 127.0.0.x for the simulator
    drone_cmd_port: int = 8889
    local_ip: str = "auto"  # auto: the drone's own address for 127.x, else the interface routing to it
    local_cmd_port: int = 0  # any free port: the drone answers the sender's port, and 8889 may be the simulator's
    state_port: int = 8890  # local port the drone sends state to
    video_port: int = 11111  # local port the drone sends video to
    command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S  # movements (takeoff can take ~5 s)
    query_timeout_s: float = DEFAULT_QUERY_TIMEOUT_S  # reads and other repeat-safe commands
    retries: int = DEFAULT_RETRIES  # extra attempts, repeat-safe commands only
    connect_state_timeout_s: float = 3.0  # how long connect() waits for the first state packet
    rc_rate_hz: float = 20.0
    rc_max_age_s: float = 0.5
    video_queue_size: int = 8
    accept_state_from_any: bool = False  # True: do not filter state/video by the drone's IP

    def __post_init__(self) -> None:
        for name in ("drone_cmd_port", "local_cmd_port", "state_port", "video_port"):
            port = getattr(self, name)
            if not 0 <= port <= 65535:
                raise ConfigError(f"TelloConfig.{name}: {port} is not a UDP port")
        for name in ("command_timeout_s", "query_timeout_s", "connect_state_timeout_s", "rc_rate_hz", "rc_max_age_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"TelloConfig.{name}: must be > 0, got {value!r}")
        if self.retries < 0 or self.video_queue_size < 1:
            raise ConfigError("TelloConfig: retries must be >= 0 and video_queue_size >= 1")


class Tello(Closing):
    """One Tello. Opening binds the sockets and starts the state and video receivers; ``connect()``
    enters SDK mode. Use as a context manager, or call ``close()``.

    Sign conventions at this API: distances in metres, angles in radians, speeds in m/s. ``set_rc``
    takes stick fractions in the Tello's rc sense (+right, +forward, +up, +clockwise), see ``tello.rc``.
    """

    def __init__(
        self,
        config: TelloConfig | None = None,
        observer: LinkObserver | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.config = cfg = config or TelloConfig()
        self._observer = observer
        self._clock = clock
        source_ip = None if cfg.accept_state_from_any else cfg.drone_ip
        self.local_ip = local_ip = resolve_local_ip(cfg.local_ip, cfg.drone_ip)
        opened: list[CommandChannel | StateReceiver | VideoReceiver] = []
        try:
            self._channel = CommandChannel(
                cfg.drone_ip,
                cfg.drone_cmd_port,
                (local_ip, cfg.local_cmd_port),
                observer=observer,
                clock=clock,
                command_timeout_s=cfg.command_timeout_s,
                query_timeout_s=cfg.query_timeout_s,
                retries=cfg.retries,
            )
            opened.append(self._channel)
            self._state = StateReceiver(source_ip, (local_ip, cfg.state_port), observer=observer, clock=clock)
            opened.append(self._state)
            self._video = VideoReceiver(
                source_ip,
                (local_ip, cfg.video_port),
                observer=observer,
                clock=clock,
                queue_size=cfg.video_queue_size,
            )
            opened.append(self._video)
        except BaseException:
            for part in reversed(opened):
                part.close()
            raise
        self._rc = RcSender(self._channel.send_no_reply, cfg.rc_rate_hz, cfg.rc_max_age_s, clock=clock)
        self._closed = False

    # ---------------------------------------------------------------- lifecycle

    def close(self) -> None:
        """Stop the rc, state and video threads and close every socket. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._rc.close()
        self._video.close()
        self._state.close()
        self._channel.close()

    def check(self) -> None:
        """Re-raise (as WorkerFailed) a failure of any background thread."""
        self._rc.check()
        self._state.check()
        self._video.check()

    def connect(self) -> TelloState:
        """Enter SDK mode (``command``, retried) and wait for the first state packet, which is returned.

        Raises TelloTimeout when the drone does not answer or sends no state within
        ``connect_state_timeout_s`` (check that the state port is reachable).
        """
        self.send("command")
        state = self._state.wait_state(self.config.connect_state_timeout_s)
        if state is None:
            raise TelloTimeout(
                f"first state packet on port {self.config.state_port}", self.config.connect_state_timeout_s
            )
        return state

    # ---------------------------------------------------------------- raw access

    def send(self, command: str, timeout_s: float | None = None) -> str:
        """Send any SDK command through the channel's rules (see ``tellonav.tello.commands``).

        A failed rc thread does not block commands (``land`` must still go out); ``check()`` reports it."""
        return self._channel.send(command, timeout_s)

    @property
    def channel(self) -> CommandChannel:
        return self._channel

    @property
    def state(self) -> TelloState | None:
        """The newest state packet, or None before the first."""
        return self._state.latest()

    @property
    def state_receiver(self) -> StateReceiver:
        return self._state

    @property
    def frames(self) -> VideoReceiver:
        """The video receiver: ``frames.latest()``, ``frames.wait_frame(after_index, timeout_s)``."""
        return self._video

    # ---------------------------------------------------------------- reads

    def query_battery(self) -> float:
        """Battery as a fraction 0..1."""
        return protocol.parse_fraction(self.send("battery?"))

    def query_height_m(self) -> float:
        return protocol.parse_height_m(self.send("height?"))

    def query_tof_m(self) -> float:
        return protocol.parse_tof_m(self.send("tof?"))

    def query_baro_m(self) -> float:
        return protocol.parse_baro_m(self.send("baro?"))

    def query_speed_mps(self) -> float:
        """The speed setting used by movement commands, m/s."""
        return protocol.parse_speed_mps(self.send("speed?"))

    def query_flight_time_s(self) -> float:
        return protocol.parse_duration_s(self.send("time?"))

    def query_temperature_c(self) -> tuple[float, float]:
        """(lowest, highest) temperature, °C."""
        return protocol.parse_temperature_c(self.send("temp?"))

    def query_attitude_rad(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) radians, forward-left-up."""
        return protocol.parse_attitude_rad(self.send("attitude?"))

    def query_acceleration_mps2(self) -> tuple[float, float, float]:
        return protocol.parse_acceleration_mps2(self.send("acceleration?"))

    def query_wifi_snr(self) -> int:
        return protocol.parse_int(self.send("wifi?"))

    def query_sdk(self) -> str:
        """``"2.0"``, ``"3.0"``...; ``"1.3"`` when the drone does not know ``sdk?`` (SDK 1.3 firmware)."""
        try:
            return protocol.parse_sdk_version(self.send("sdk?"))
        except CommandRejected as e:
            if e.reply.strip().lower().startswith(("unknown command", "unknow command")):
                return "1.3"
            raise

    def query_serial(self) -> str:
        return self.send("sn?").strip()

    # ---------------------------------------------------------------- control (each sent exactly once)

    def takeoff(self, attempts: int = 3) -> None:
        """Take off; return only once the state shows the drone airborne, never taking off twice.

        A late ``ok`` of an earlier command, a lost ``ok`` and a lost ``takeoff`` look alike from the
        replies; the state stream tells them apart (:func:`tellonav.tello.verify.verified_action`)."""
        verified_action(self.send, self._wait_state, self._clock, "takeoff", True, attempts)

    def land(self, attempts: int = 3) -> None:
        """Land; return once the state shows the drone on the ground (``land`` is resent only when the
        state shows it still flying)."""
        verified_action(self.send, self._wait_state, self._clock, "land", False, attempts)

    def _wait_state(self, timeout_s: float, after_ns: int) -> tuple[TelloState, int] | None:
        state = self._state.wait_state(timeout_s, after_stamp_ns=after_ns)
        return None if state is None else (state, state.stamp_ns)

    def emergency(self) -> None:
        """Stop the motors now. Sent without waiting for the command lock or a reply, so a command in
        flight cannot delay it; its ``ok``, if any, is discarded as a late reply."""
        self._channel.send_no_reply("emergency")
        self._rc.close()  # after the stop: the rc stream must not delay it

    def stop(self) -> None:
        """Hover in place (SDK 2.0)."""
        self.send("stop")

    def streamon(self) -> None:
        self.send("streamon")

    def streamoff(self) -> None:
        self.send("streamoff")

    def move_up(self, distance_m: float) -> None:
        self.send(protocol.format_move("up", distance_m))

    def move_down(self, distance_m: float) -> None:
        self.send(protocol.format_move("down", distance_m))

    def move_left(self, distance_m: float) -> None:
        self.send(protocol.format_move("left", distance_m))

    def move_right(self, distance_m: float) -> None:
        self.send(protocol.format_move("right", distance_m))

    def move_forward(self, distance_m: float) -> None:
        self.send(protocol.format_move("forward", distance_m))

    def move_back(self, distance_m: float) -> None:
        self.send(protocol.format_move("back", distance_m))

    def rotate(self, angle_rad: float) -> None:
        """Yaw by ``angle_rad``, positive counter-clockwise seen from above (forward-left-up)."""
        self.send(protocol.format_rotate(angle_rad))

    def rotate_cw(self, angle_rad: float) -> None:
        self.send(protocol.format_cw(angle_rad))

    def rotate_ccw(self, angle_rad: float) -> None:
        self.send(protocol.format_ccw(angle_rad))

    def flip(self, direction: str) -> None:
        self.send(protocol.format_flip(direction))

    def go(self, x_m: float, y_m: float, z_m: float, speed_mps: float) -> None:
        self.send(protocol.format_go(x_m, y_m, z_m, speed_mps))

    def set_speed(self, speed_mps: float) -> None:
        self.send(protocol.format_speed(speed_mps))

    # ---------------------------------------------------------------- rc stream

    def set_rc(self, lr: float, fb: float, ud: float, yaw: float) -> None:
        """New stick setpoint (fractions -1..1: +right, +forward, +up, +clockwise). The rc stream starts
        at the first call and sends ``rc 0 0 0 0`` whenever the newest setpoint is older than
        ``rc_max_age_s``. ValueError for NaN/inf."""
        self._rc.check()
        self._rc.set(lr, fb, ud, yaw)
        self._rc.start()

    @property
    def rc(self) -> RcSender:
        return self._rc
