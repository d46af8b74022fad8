"""The simulated Tello on UDP: a :class:`~tellonav.sim.drone.SimTello` behind real sockets.

Like a real Tello (which is 192.168.10.1; here loopback only, default 127.0.0.1, several drones on
127.0.0.2, 127.0.0.3…):
- commands arrive on ``address:cmd_port`` (8889); replies go back to the sender's address and port;
- once in SDK mode, state text goes at ``state_hz`` (10 Hz) to ``sender_ip:state_port`` (8890);
- after ``streamon``, H.264 (Annex-B, SPS/PPS before each keyframe) at ``fps`` (30) goes to
  ``sender_ip:video_port`` (11111) in 1460-byte datagrams, the last of each access unit shorter.
State and video are SENT FROM the drone's own address (clients key drones by source IP), from
ephemeral ports, so a client may bind the same port numbers on 0.0.0.0.

Time: the simulated clock is ``time_scale`` x the wall clock (monotonic) since the server started;
``stamp_ns`` values (ground truth, drone) are simulated nanoseconds from 0. ``time_scale > 1`` makes
everything (take-off, auto-land, battery, state rate, video frame rate) happen faster in wall time;
video keeps its simulated 30 fps only while render+encode keep up (frames that cannot be made in time
are skipped, so the stream then has fewer frames per simulated second). For exact, clock-free
stepping use :class:`~tellonav.sim.drone.SimTello` directly (lock-step; what ``tellonav sim record``
builds on).

Threads: one for commands/state/ground truth, one for video. A thread that fails stores its
exception, logs it and stops the server; :meth:`SimServer.check` and :meth:`SimServer.close` raise it
as :class:`~tellonav.errors.WorkerFailed`.
"""

from __future__ import annotations

import heapq
import ipaddress
import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tellonav.camera import CameraModel
from tellonav.closing import Closing
from tellonav.course import Course
from tellonav.errors import ConfigError, WorkerFailed
from tellonav.geometry import Transform
from tellonav.messages import GroundTruth, LinkObserver
from tellonav.sim import limits
from tellonav.sim.drone import DroneConfig, SimTello
from tellonav.sim.faults import FaultConfig, FaultInjector
from tellonav.sim.physics import BodyState

log = logging.getLogger(__name__)

VIDEO_PAYLOAD_BYTES = 1460
LOOPBACK = ipaddress.IPv4Network("127.0.0.0/8")


@dataclass(frozen=True)
class SimConfig:
    """How the simulated Tello is served. Ports 0 bind ephemeral ports (see ``SimServer.cmd_port``)."""

    address: str = "127.0.0.1"
    cmd_port: int = 8889
    state_port: int = 8890  # destination port of state packets (on the client's IP)
    video_port: int = 11111  # destination port of video packets
    drone: DroneConfig = field(default_factory=DroneConfig)
    time_scale: float = 1.0  # simulated seconds per wall second
    fps: float = 30.0  # simulated frames per simulated second
    keyframe_interval: int = 30  # frames between keyframes
    video_latency_s: float = 0.0  # simulated delay between a frame's pose and its first packet
    video: bool = True  # False: no renderer at all (streamon still answers ok)
    render_options: object | None = None  # tellonav.sim.render.RenderOptions; None: its defaults
    faults: FaultConfig = field(default_factory=FaultConfig)
    state_hz: float = 10.0
    ground_truth_hz: float = 100.0  # rate of ``LinkObserver.on_ground_truth`` calls (simulated)
    tick_s: float = 0.004  # wall period of the control loop

    def __post_init__(self) -> None:
        # This machine may only talk to loopback; a real deployment would not use the simulator. Parsed as
        # an address, never looked up as a name (127.0.0.300 is not an address).
        try:
            loopback = ipaddress.IPv4Address(self.address) in LOOPBACK
        except ValueError:
            loopback = False
        if not loopback:
            raise ConfigError(f"the simulator binds loopback addresses only (127.0.0.0/8), got {self.address!r}")
        for name, within in (("time_scale", limits.TIME_SCALE), ("fps", limits.FPS),
                             ("keyframe_interval", limits.KEYFRAME_INTERVAL), ("video_latency_s", limits.VIDEO_LATENCY),
                             ("ground_truth_hz", limits.TRUTH_HZ)):
            if getattr(self, name) not in within:
                raise ConfigError(f"{name}: {within.requirement()}, got {getattr(self, name)}")
        if not (math.isfinite(self.state_hz) and self.state_hz > 0 and math.isfinite(self.tick_s) and self.tick_s > 0):
            raise ConfigError(f"state_hz and tick_s must be > 0, got {self.state_hz} and {self.tick_s}")
        for name in ("cmd_port", "state_port", "video_port"):
            if not 0 <= getattr(self, name) <= 65535:
                raise ConfigError(f"{name} must be a port number, got {getattr(self, name)}")


class SimServer(Closing):
    """A simulated Tello serving UDP on ``config.address``. Starts on construction; use as a context."""

    def __init__(self, course: Course, camera: CameraModel, config: SimConfig | None = None,
                 observer: LinkObserver | None = None) -> None:
        self.course = course
        self.camera = camera
        self.config = config or SimConfig()
        self.observer = observer
        c = self.config
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._failure: BaseException | None = None
        self._video_ready = threading.Event()
        self.drone = SimTello.from_course(course, c.drone)
        self._faults_ctl = FaultInjector(c.faults)
        self._faults_video = FaultInjector(c.faults)  # the video thread owns its own draws
        self._client: tuple[str, int] | None = None
        self._truth = self.drone.ground_truth()
        self._body: BodyState = self.drone.body
        self._streaming = False
        # Counters for tests and diagnostics; state_ticks counts state packets due (sent or dropped).
        self.sent_counts = {"reply": 0, "state_ticks": 0, "state": 0, "stray": 0, "video": 0, "frames": 0,
                            "frames_skipped": 0}
        try:
            self._cmd_sock = self._udp((c.address, c.cmd_port))
            self._state_sock = self._udp((c.address, 0))
            self._video_sock = self._udp((c.address, 0))
            self._video_sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        except OSError as e:
            self._close_sockets()
            raise ConfigError(f"cannot bind the simulator on {c.address}:{c.cmd_port}: {e}") from e
        self.cmd_port = self._cmd_sock.getsockname()[1]
        self._wall0_ns = time.monotonic_ns()
        self._threads = [
            threading.Thread(target=self._guard, args=(self._control_loop,), name="sim-control", daemon=True),
            threading.Thread(target=self._guard, args=(self._video_loop,), name="sim-video", daemon=True),
        ]
        for t in self._threads:
            t.start()

    @staticmethod
    def _udp(addr: tuple[str, int]) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(addr)
        return s

    # public -----------------------------------------------------------------------------------------
    def sim_time_ns(self) -> int:
        """The simulated clock, nanoseconds since the server started."""
        return round((time.monotonic_ns() - self._wall0_ns) * self.config.time_scale)

    def mono_ns_of(self, sim_ns: int) -> int:
        """This machine's monotonic clock (ns) at the moment the simulated clock reads ``sim_ns``: what
        the driver's stamps are on, so a flight's estimates can be compared with the truth."""
        return self._wall0_ns + round(sim_ns / self.config.time_scale)

    def ground_truth(self) -> GroundTruth:
        """The latest true ``world_T_body`` (simulated stamp)."""
        with self._lock:
            return self._truth

    def body_state(self) -> BodyState:
        with self._lock:
            return self._body

    def with_drone(self, fn: Callable[[SimTello], object]) -> object:
        """Run ``fn(drone)`` under the server's lock (for tests and tools that inspect the drone)."""
        with self._lock:
            return fn(self.drone)

    def wait_video_ready(self, timeout_s: float = 30.0) -> bool:
        """Wait until the renderer is built (the first frames after streamon then come without delay)."""
        return self._video_ready.wait(timeout_s)

    def check(self) -> None:
        """Raise :class:`WorkerFailed` if a server thread has died."""
        if self._failure is not None:
            raise WorkerFailed(f"simulator thread failed: {self._failure!r}") from self._failure

    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def close(self) -> None:
        """Stop the threads, close the sockets; raise the failure of a thread if there was one."""
        self._stop.set()
        for t in self._threads:
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=5.0)
        self._close_sockets()
        self.check()

    def _close_sockets(self) -> None:
        for name in ("_cmd_sock", "_state_sock", "_video_sock"):
            s = getattr(self, name, None)
            if s is not None:
                s.close()

    # threads ----------------------------------------------------------------------------------------
    def _guard(self, loop: Callable[[], None]) -> None:
        try:
            loop()
        except BaseException as e:  # stored and re-raised by check() and close()
            if not self._stop.is_set():
                self._failure = e
                log.exception("simulator thread %s failed", threading.current_thread().name)
            self._stop.set()

    def _wall_of(self, sim_ns: int) -> float:
        """Wall-clock (monotonic) seconds at which the simulated clock reads ``sim_ns``."""
        return (self._wall0_ns + sim_ns / self.config.time_scale) * 1e-9

    def _control_loop(self) -> None:
        c = self.config
        state_period = round(1e9 / c.state_hz)
        truth_period = round(1e9 / c.ground_truth_hz)
        next_state = next_truth = 0
        outq: list[tuple[int, int, bytes, tuple[str, int]]] = []  # (due sim ns, seq, data, address)
        seq = 0
        sock = self._cmd_sock
        sock.setblocking(False)
        while not self._stop.is_set():
            select.select([sock], [], [], c.tick_s)
            now = self.sim_time_ns()
            with self._lock:
                while True:
                    try:
                        data, addr = sock.recvfrom(2048)
                    except (BlockingIOError, InterruptedError):
                        break
                    if self._faults_ctl.drop_command():
                        continue
                    self._client = (addr[0], addr[1])
                    self.drone.handle(data.decode("utf-8", errors="replace"), now)
                replies = self.drone.advance(now)
                sdk_mode = self.drone.sdk_mode
                state_text = self.drone.state_text(now) if sdk_mode and now >= next_state else None
                self._body = self.drone.body
                self._truth = GroundTruth(self.drone.stamp_ns, self._body.world_T_body)
                self._streaming = self.drone.streaming
                ports = self.drone.requested_ports
            client = self._client
            for r in replies:
                if client is None:
                    continue
                for delay in self._faults_ctl.reply_delays_ns():
                    seq += 1
                    heapq.heappush(outq, (r.due_ns + delay, seq, r.data, client))
            while outq and outq[0][0] <= now:
                _, _, data, addr = heapq.heappop(outq)
                if _send(self._cmd_sock, data, addr):
                    self.sent_counts["reply"] += 1
            if state_text is not None and client is not None:
                next_state = _next_tick(next_state, state_period, now)
                dest = (client[0], ports[0] if ports else c.state_port)
                self.sent_counts["state_ticks"] += 1
                if not self._faults_ctl.drop_state() and _send(self._state_sock, state_text.encode("ascii"), dest):
                    self.sent_counts["state"] += 1
                stray = self._faults_ctl.stray_packet()
                if stray is not None and _send(self._state_sock, stray, dest):
                    self.sent_counts["stray"] += 1
            if self.observer is not None and now >= next_truth:
                next_truth = _next_tick(next_truth, truth_period, now)
                self.observer.on_ground_truth(self._truth)

    def _video_loop(self) -> None:
        c = self.config
        period = round(1e9 / c.fps)
        latency_ns = round(c.video_latency_s * 1e9)
        pending: list[tuple[int, int, bytes]] = []  # (due sim ns, seq, datagram)
        seq = 0
        if not c.video:
            self._video_ready.set()
            return
        from tellonav.sim.encode import H264Encoder, packetize
        from tellonav.sim.render import Renderer, RenderOptions

        # Built before any streamon: setting up the renderer takes about a second.
        opts = c.render_options if c.render_options is not None else RenderOptions()
        renderer = Renderer(self.course, self.camera, opts)  # type: ignore[arg-type]
        encoder: H264Encoder | None = None
        rng = np.random.default_rng([c.drone.seed, 0x11D0])
        next_frame: int | None = None
        self._video_ready.set()
        while not self._stop.is_set():
            now = self.sim_time_ns()
            with self._lock:
                streaming = self._streaming
                world_T_body: Transform = self._truth.world_T_body
                client = self._client
                ports = self.drone.requested_ports
            if streaming and client is not None:
                if encoder is None:  # a fresh encoder per streamon: the stream starts with a keyframe
                    encoder = H264Encoder(self.camera.width or 960, self.camera.height or 720, c.fps,
                                          c.keyframe_interval)
                if next_frame is None:
                    next_frame = now
                if now >= next_frame:
                    if now - next_frame > period:  # cannot keep up: skip to the present frame
                        skipped = (now - next_frame) // period
                        self.sent_counts["frames_skipped"] += int(skipped)
                        next_frame += skipped * period
                    image = renderer.render(world_T_body * self.camera.body_T_cam, rng)
                    for unit in encoder.encode(image):
                        for pkt in packetize(unit, VIDEO_PAYLOAD_BYTES):
                            seq += 1
                            heapq.heappush(pending, (next_frame + latency_ns, seq, pkt))
                    self.sent_counts["frames"] += 1
                    next_frame += period
            else:
                next_frame = None
                encoder = None
            now = self.sim_time_ns()
            while pending and pending[0][0] <= now:
                _, _, pkt = heapq.heappop(pending)
                if client is None or self._faults_video.drop_video_packet():
                    continue
                dest = (client[0], ports[1] if ports else c.video_port)
                if _send(self._video_sock, pkt, dest):
                    self.sent_counts["video"] += 1
            wake = [next_frame] if next_frame is not None else []
            if pending:
                wake.append(pending[0][0])
            delay = (min(wake) - self.sim_time_ns()) / c.time_scale * 1e-9 if wake else 0.01
            self._stop.wait(min(0.01, max(0.0, delay)))


def _next_tick(previous: int, period: int, now: int) -> int:
    """The next due time of a periodic output; after a stall it restarts from ``now``, no burst."""
    nxt = previous + period
    return nxt if nxt > now else now + period


def _send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> bool:
    """Send one datagram; a full buffer or nobody listening loses it, as over Wi-Fi (False)."""
    try:
        sock.sendto(data, addr)
        return True
    except (BlockingIOError, ConnectionRefusedError):
        return False
