"""``tellonav control``'s process: zenoh in, the drone link out, the core in between. An edge.

Subscribes to the SLAM service's ``tellonav/<name>/pose``, ``map`` (and asks its queryable once at start),
``state`` and ``health``, and watches its liveliness token ``alive/slam``; declares its own
``alive/control`` (the service sends ``rc 0 0 0 0`` when it disappears in flight: a frozen controller
cannot stop the drone itself). Publishes ``tellonav/<name>/control`` and ``control/event``
(control/wire.py) and writes them, and every command it sends, to its flight log.

The loop wakes on each new pose, and at least every 50 ms: it steps the core (control/controller.py),
sends the sticks at once when the pose was new (the rc sender repeats them at 20 Hz), and hands a
flight command to the link's worker.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from control import wire as control_wire
from control.controller import (
    CommandResult,
    ControlInputs,
    Controller,
    ControlOutput,
    ControlStatus,
    FlightSummary,
    HealthInput,
    OperatorKey,
    PoseInput,
    StateInput,
)
from control.events import ControlEvent, EventKind
from control.law import Sticks
from control.link import FlightLink
from slam import wire
from slam.types import MapEstimate
from tellonav.bus import DEFAULT_ENDPOINT, BusConfig, open_session, topic
from tellonav.errors import DecodeError, TellonavError
from tellonav.log import topics
from tellonav.messages import TelloState
from tellonav.tello.udp import resolve_local_ip

log = logging.getLogger("tellonav.control")
T = TypeVar("T")

TICK_S = 0.05


class Operator(Protocol):
    """Where hand input comes from (the terminal UI) and where the status goes."""

    def poll(self, now_ns: int) -> tuple[tuple[OperatorKey, ...], Sticks | None, int]: ...

    def show(self, output: ControlOutput) -> None: ...

    def event(self, line: str) -> None: ...


class Inbox:
    """The newest message of each kind from the SLAM service, with its receive time (thread-safe)."""

    def __init__(self, clock: Callable[[], int]) -> None:
        self._clock = clock
        self._cond = threading.Condition()
        self.pose: PoseInput | None = None
        self.map: MapEstimate | None = None
        self.state: StateInput | None = None
        self.health: HealthInput | None = None
        self.slam_alive = False
        self.decode_errors = 0
        self._seq = 0
        self.transit_ms: deque[float] = deque(maxlen=20000)  # publication -> receipt (same machine only)

    def _decode(self, what: str, decode: Callable[[bytes], T], sample: Any) -> T | None:
        """The message ``sample`` carries, or None (counted and logged) when it is not a good ``what``."""
        try:
            return decode(sample.payload.to_bytes())
        except DecodeError as e:
            with self._cond:
                self.decode_errors += 1
            log.warning("ignored a bad %s message: %s", what, e)
            return None

    def on_pose(self, sample: Any) -> None:
        now = self._clock()
        if (msg := self._decode("pose", wire.decode_pose, sample)) is None:
            return
        with self._cond:
            self._seq += 1
            self.pose = PoseInput(msg, now, self._seq)
            self.transit_ms.append((now - msg.estimate.stamp_ns) / 1e6 - msg.latency_ms)
            self._cond.notify_all()

    def on_map(self, sample: Any) -> None:
        if (m := self._decode("map", wire.decode_map, sample)) is None:
            return
        with self._cond:
            if self.map is None or m.version >= self.map.version or not m.markers:
                self.map = m

    def on_state(self, sample: Any) -> None:
        now = self._clock()
        if (msg := self._decode("state", wire.decode_state, sample)) is None:
            return
        with self._cond:
            self.state = StateInput(msg.state, now)
            self._cond.notify_all()

    def on_health(self, sample: Any) -> None:
        if (h := self._decode("health", wire.decode_health, sample)) is None:
            return
        with self._cond:
            self.health = HealthInput(h, self._clock())

    def on_alive(self, sample: Any) -> None:
        import zenoh

        with self._cond:
            self.slam_alive = sample.kind == zenoh.SampleKind.PUT

    def wait_pose(self, after_seq: int, timeout_s: float) -> bool:
        """Block until a pose newer than ``after_seq`` (True) or the timeout (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.pose is not None and self.pose.seq > after_seq, timeout_s)

    def wait_state(self, timeout_s: float, after_ns: int) -> tuple[TelloState, int] | None:
        """The newest state received after ``after_ns`` (this clock) and its receive time."""
        with self._cond:
            if not self._cond.wait_for(lambda: self.state is not None and self.state.received_ns > after_ns, timeout_s):
                return None
            assert self.state is not None
            return self.state.state, self.state.received_ns

    def snapshot(self) -> tuple[PoseInput | None, MapEstimate | None, StateInput | None, HealthInput | None, bool]:
        with self._cond:
            return self.pose, self.map, self.state, self.health, self.slam_alive


@dataclass(frozen=True)
class NodeConfig:
    name: str
    drone_ip: str
    drone_port: int = 8889
    local_ip: str = "auto"
    bus: BusConfig = field(default_factory=lambda: BusConfig(connect=(DEFAULT_ENDPOINT,)))
    log_path: Path | None = None
    wait_for_slam_s: float = 30.0
    foxglove_port: int | None = None  # serve the log's channels live on 127.0.0.1 (tellonav/live.py)


class ControlNode:
    """One controller process. ``run()`` returns the flight's summary once the flight is over."""

    def __init__(
        self,
        config: NodeConfig,
        controller: Controller,
        operator: Operator | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        out: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.core = controller
        self.operator = operator
        self.clock = clock
        self.out = out or (lambda line: print(line, flush=True))
        self.inbox = Inbox(clock)
        self._stop_reason: str | None = None
        self._t0 = clock()
        self.frame_to_rc_ms: deque[float] = deque(maxlen=20000)

    def request_stop(self, reason: str) -> None:
        """From a signal handler: land (if flying) and end."""
        self._stop_reason = reason

    def _print_event(self, e: ControlEvent) -> None:
        line = f"tellonav control: {e.line(self._t0)}"
        if self.operator is not None:
            self.operator.event(line)
        else:
            self.out(line)

    def run(self) -> FlightSummary:
        c = self.config
        flight_log = None
        if c.log_path is not None:
            from tellonav.log.writer import FlightLogWriter

            c.log_path.parent.mkdir(parents=True, exist_ok=True)
            flight_log = FlightLogWriter.open(c.log_path)
            flight_log.write_metadata("control", {"drone": c.drone_ip, "name": c.name})
        from tellonav.live import null_writer, serve_live
        from tellonav.log.handler import logging_to

        live = c.foxglove_port is not None
        if flight_log is None and live:
            flight_log = null_writer()  # the live view mirrors a writer that keeps nothing
        try:
            with (
                serve_live(flight_log, live, c.foxglove_port or 0, "control"),
                logging_to(flight_log),
                open_session(c.bus) as session,
            ):
                return self._run(session, flight_log)
        finally:
            if flight_log is not None:
                flight_log.close()

    def _run(self, session: Any, flight_log: Any) -> FlightSummary:
        c = self.config
        name = c.name
        inbox = self.inbox
        subs = [
            session.declare_subscriber(topic(name, "pose"), inbox.on_pose),
            session.declare_subscriber(topic(name, "map"), inbox.on_map),
            session.declare_subscriber(topic(name, "state"), inbox.on_state),
            session.declare_subscriber(topic(name, "health"), inbox.on_health),
            session.liveliness().declare_subscriber(topic(name, "alive/slam"), inbox.on_alive, history=True),
        ]
        status_pub = session.declare_publisher(topic(name, "control"))
        event_pub = session.declare_publisher(topic(name, "control/event"))
        token = session.liveliness().declare_token(topic(name, "alive/control"))
        link: FlightLink | None = None
        try:
            self._wait_for_slam(session)
            local_ip = resolve_local_ip(c.local_ip, c.drone_ip)
            link = FlightLink(
                c.drone_ip, c.drone_port, local_ip, inbox.wait_state, observer=flight_log, clock=self.clock
            )
            link.enter_sdk()
            return self._loop(link, flight_log, status_pub, event_pub)
        finally:
            if link is not None:
                link.close()
            for entity in (token, status_pub, event_pub, *subs):
                try:
                    entity.undeclare()
                except Exception as e:  # closing must not hide why the loop ended
                    log.debug("undeclare failed: %s", e)

    def _wait_for_slam(self, session: Any) -> None:
        deadline = time.monotonic() + self.config.wait_for_slam_s
        self.out(f"tellonav control: waiting for the SLAM service of {self.config.name!r}")
        while not self.inbox.slam_alive:
            if self._stop_reason is not None:
                raise TellonavError(f"stopped ({self._stop_reason}) while waiting for the SLAM service")
            if time.monotonic() > deadline:
                raise TellonavError(
                    f"no SLAM service for drone {self.config.name!r} within {self.config.wait_for_slam_s:.0f} s "
                    f"(start `tellonav slam --name {self.config.name}`; zenoh {list(self.config.bus.connect)})"
                )
            time.sleep(0.05)
        for reply in session.get(topic(self.config.name, "map"), timeout=2.0):
            if reply.ok is not None:
                self.inbox.on_map(reply.ok)

    def _loop(self, link: FlightLink, flight_log: Any, status_pub: Any, event_pub: Any) -> FlightSummary:
        core = self.core
        inbox = self.inbox
        last_seq = 0
        pending: list[CommandResult] = []
        stop_sent = False
        while True:
            got_pose = inbox.wait_pose(last_seq, TICK_S)
            link.check()
            now = self.clock()
            pose, map_, state, health, alive = inbox.snapshot()
            if pose is not None:
                last_seq = pose.seq
            pending.extend(link.results())
            keys: tuple[OperatorKey, ...] = ()
            manual: Sticks | None = None
            manual_ns = 0
            if self.operator is not None:
                keys, manual, manual_ns = self.operator.poll(now)
            stop = self._stop_reason if not stop_sent else None
            stop_sent = stop_sent or stop is not None
            out = core.step(
                ControlInputs(
                    now,
                    pose,
                    map_,
                    state,
                    health,
                    alive,
                    pending.pop(0) if pending else None,
                    keys,
                    manual,
                    manual_ns,
                    stop,
                )
            )
            if out.command is not None:
                link.submit(out.command)
            if out.sticks is not None:
                sent_now = link.set_sticks(out.sticks, send_now=got_pose)
                if sent_now and pose is not None:
                    sent_ns = self.clock()
                    est = pose.message.estimate
                    self.frame_to_rc_ms.append((sent_ns - est.stamp_ns) / 1e6)
                    if flight_log is not None:
                        # stamps on this machine's monotonic clock: meaningful when the service runs here too
                        timing = {
                            "frame_ns": est.stamp_ns,
                            "published_ns": est.stamp_ns + round(pose.message.latency_ms * 1e6),
                            "received_ns": pose.received_ns,
                            "rc_sent_ns": sent_ns,
                        }
                        flight_log.write_json(
                            "/control/timing", sent_ns, timing, "tellonav.control_timing", {"type": "object"}
                        )
            for e in out.events:
                self._print_event(e)
                data = control_wire.event_dict(self.config.name, e)
                event_pub.put(control_wire.dump(data))
                if flight_log is not None:
                    flight_log.write_json(
                        "/control/event", e.stamp_ns, data, "tellonav.control_event", {"type": "object"}
                    )
            status = control_wire.status_dict(self.config.name, out.status)
            status_pub.put(control_wire.dump(status))
            if flight_log is not None:
                flight_log.write_json("/control/status", now, status, "tellonav.control", {"type": "object"})
                if out.status.world_T_body is not None:
                    flight_log.write_pose("/control/world_T_body", now, "world", out.status.world_T_body)
                log_target(flight_log, now, out.status, map_)
            if self.operator is not None:
                self.operator.show(out)
            if out.finished and not pending:
                link.rc.close()
                summary = core.summary(now)
                if flight_log is not None:
                    flight_log.write_json(
                        "/control/summary", now, _summary_dict(summary), "tellonav.control_summary", {"type": "object"}
                    )
                return summary


def log_target(flight_log: Any, stamp_ns: int, status: ControlStatus, map_: MapEstimate | None) -> None:
    """``/control/target``, the target marker's ``world_T_marker`` (PoseInFrame, frame world) from the map
    the controller flies on, and ``/control/error``, while there is an error to a mapped target."""
    error = control_wire.error_dict(status)
    if error is None or map_ is None or status.target_id not in map_.ids:
        return
    flight_log.write_pose(topics.CONTROL_TARGET, stamp_ns, "world", map_.marker(status.target_id).world_T_marker)
    flight_log.write_json(
        topics.CONTROL_ERROR, stamp_ns, error, topics.CONTROL_ERROR_SCHEMA_NAME, topics.CONTROL_ERROR_JSON_SCHEMA
    )


def _summary_dict(s: FlightSummary) -> dict[str, Any]:
    return {
        "completed": s.completed,
        "ended": s.ended,
        "flight_time_s": s.flight_time_s,
        "visited": list(s.visited),
        "failsafes": list(s.failsafes),
        "latency_s": s.latency_s,
    }


def percentile_ms(values: deque[float] | list[float], q: float) -> float:
    return float(np.percentile(list(values), q)) if values else float("nan")


__all__ = ["ControlNode", "EventKind", "Inbox", "NodeConfig", "percentile_ms"]
