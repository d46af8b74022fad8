"""``tellonav slam``: the live localisation service.

Reads video and state from the drone (a Tello or the simulator, through the driver) or replays a
flight log, runs detection and the estimator on the newest frame, and publishes over zenoh under
``tellonav/<drone>/``: ``pose`` (every localised frame), ``map`` (when it changes, and as a queryable
so a late subscriber gets it at once), ``detections``, ``state`` (the Tello state, for the controller),
``health`` (once a second) and a liveliness token ``tellonav/<drone>/alive/slam``. Message encoding:
slam/wire.py and the README. Estimates also go into the flight log beside the raw data.

This module is an edge: sockets, zenoh, files, clocks and threads live here, the cores in slam.pipeline.
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from slam import wire
from slam.inputs import InputFrame
from slam.pipeline import MapUpdate, SlamPipeline, StepResult
from slam.scene import SlamScene
from slam.types import MapEstimate
from tellonav.bus import topic
from tellonav.messages import TelloState, is_on_ground

log = logging.getLogger("tellonav.slam")

DEGRADED_FOR_NS = 10_000_000_000  # health says degraded this long after an estimator failure
HEALTH_PERIOD_NS = 1_000_000_000
LOST_AFTER_NS = 1_000_000_000  # localised before, but no frame since this long: health says lost
LATENCY_BIN_MS = 0.1  # the whole run's latency histogram: 0.1 ms bins up to 2 s
LATENCY_BINS = 20_000
FULL_GC_PERIOD_NS = 60_000_000_000  # Python's full collections between frames at most this often


class SlamPublisher:
    """The zenoh side of the service: publishers, the map queryable and the liveliness token."""

    def __init__(self, session: Any, drone: str) -> None:
        self.drone = drone
        self._session = session
        self._pose = session.declare_publisher(topic(drone, "pose"))
        self._map = session.declare_publisher(topic(drone, "map"))
        self._det = session.declare_publisher(topic(drone, "detections"))
        self._health = session.declare_publisher(topic(drone, "health"))
        self._state = session.declare_publisher(topic(drone, "state"))
        self._map_bytes: bytes | None = None
        self._lock = threading.Lock()
        self._queryable = session.declare_queryable(topic(drone, "map"), self._answer_map)
        self._token = session.liveliness().declare_token(topic(drone, "alive/slam"))

    def _answer_map(self, query: Any) -> None:
        with self._lock:
            data = self._map_bytes
        if data is not None:
            query.reply(topic(self.drone, "map"), data)

    def pose(self, data: bytes) -> None:
        self._pose.put(data)

    def map(self, data: bytes) -> None:
        with self._lock:
            self._map_bytes = data
        self._map.put(data)

    def detections(self, data: bytes) -> None:
        self._det.put(data)

    def health(self, data: bytes) -> None:
        self._health.put(data)

    def state(self, data: bytes) -> None:
        self._state.put(data)

    def close(self) -> None:
        for entity in (self._token, self._queryable, self._pose, self._map, self._det, self._health, self._state):
            try:
                entity.undeclare()
            except Exception as e:  # closing must not hide the reason the service stopped
                log.debug("undeclare failed: %s", e)


class RunHistogram:
    """Milliseconds over a whole run in ``LATENCY_BIN_MS`` bins, so that a day's flight holds no more
    memory than a minute's; the last bin holds everything from ``LATENCY_BINS`` bins on."""

    def __init__(self) -> None:
        self._bins = np.zeros(LATENCY_BINS + 1, dtype=np.int64)

    def add(self, ms: float) -> None:
        self._bins[min(max(int(ms / LATENCY_BIN_MS), 0), LATENCY_BINS)] += 1

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (ms, the bin's middle); NaN before the first value."""
        n = int(self._bins.sum())
        if n == 0:
            return float("nan")
        rank = max(1, math.ceil(q / 100 * n))
        return (int(np.searchsorted(np.cumsum(self._bins), rank)) + 0.5) * LATENCY_BIN_MS


class Stats:
    """Per-frame bookkeeping for the health message and the summary (milliseconds).

    ``percentile`` is over the last ``window`` frames (health's, about 10 s); ``run_percentile`` over the
    whole run (``RunHistogram``). ``skipped`` counts decoded pictures never estimated because a newer one
    was waiting. ``compute`` and ``compute_cpu`` are the whole run's detection and localisation per frame,
    on the wall clock and in the service thread's CPU time: a wall time well over the CPU time is a frame
    that waited for a core (another process, or OpenCV's own workers), not one that needed more work.
    """

    def __init__(self, window: int = 300) -> None:
        self.frames = 0
        self.localised = 0
        self.skipped = 0
        self.latency_ms: deque[float] = deque(maxlen=window)
        self.frame_stamps: deque[int] = deque(maxlen=window)
        self.last_localised_ns: int | None = None  # the newest localised frame's stamp
        self._latency = RunHistogram()
        self.compute = RunHistogram()
        self.compute_cpu = RunHistogram()

    def add(
        self,
        stamp_ns: int,
        latency_ms: float,
        localised: bool,
        compute_ms: float | None = None,
        compute_cpu_ms: float | None = None,
    ) -> None:
        self.frames += 1
        self.localised += int(localised)
        if localised:
            self.last_localised_ns = stamp_ns
        self.latency_ms.append(latency_ms)
        self.frame_stamps.append(stamp_ns)
        self._latency.add(latency_ms)
        if compute_ms is not None:
            self.compute.add(compute_ms)
        if compute_cpu_ms is not None:
            self.compute_cpu.add(compute_cpu_ms)

    def skip(self, n: int) -> None:
        """``n`` pictures were passed over for a newer one."""
        self.skipped += n

    def run_percentile(self, q: float) -> float:
        """The ``q``-th percentile of the latency over every frame so far (ms, the bin's middle)."""
        return self._latency.percentile(q)

    def fps(self) -> float:
        if len(self.frame_stamps) < 2 or self.frame_stamps[-1] == self.frame_stamps[0]:
            return float("nan")
        return (len(self.frame_stamps) - 1) * 1e9 / (self.frame_stamps[-1] - self.frame_stamps[0])

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.latency_ms, q)) if self.latency_ms else float("nan")


class SlamService:
    """Runs the pipeline on frames and states from a source and fans the results out.

    ``source`` yields ``InputFrame`` items (a picture or a state). ``clock_ns`` is the edge's monotonic
    clock; the latency of a frame is from its receive stamp (same clock) to the moment its pose is published.
    """

    def __init__(
        self,
        pipeline: SlamPipeline,
        publisher: SlamPublisher | None,
        flight_log: Any | None = None,
        clock_ns: Any = time.monotonic_ns,
        latency_from_stamp: bool = True,
        newer_frame_waiting: Callable[[int], bool] | None = None,
        cpu_clock_ns: Callable[[], int] = time.thread_time_ns,
    ) -> None:
        self.pipeline = pipeline
        self.publisher = publisher
        self.flight_log = flight_log
        self._scene = None if flight_log is None else SlamScene(flight_log, pipeline.camera)
        self.clock_ns = clock_ns
        self.cpu_clock_ns = cpu_clock_ns  # this thread's CPU time: what a frame's compute cost, waits aside
        self.latency_from_stamp = latency_from_stamp
        self.stats = Stats()
        self.drone = publisher.drone if publisher else "replay"
        self._last_health_ns = 0
        self._last_state: TelloState | None = None
        self._failure: tuple[int, str] | None = None  # (clock_ns, message) of the newest estimator failure
        self._last_status = ""
        # whether a frame newer than the one of this stamp waits already (live: the driver's newest)
        self.newer_frame_waiting = newer_frame_waiting or (lambda stamp_ns: False)
        self._deferred = False  # the last frame's map update waits behind this one

    @property
    def last_map(self) -> MapEstimate | None:
        """The newest map the service published."""
        return self.pipeline.last_map

    def on_state(self, state: TelloState) -> None:
        self.pipeline.step(InputFrame(state.stamp_ns, state=state))
        self._last_state = state
        if self.publisher:
            self.publisher.state(wire.encode_state(self.drone, state))

    def on_frame(self, frame: InputFrame) -> StepResult:
        """One picture: detection and localisation, the pose published at once (its latency ends there),
        then the map's update (iSAM2), the new map, the log and the health: the graph's work waits for
        no frame, and when a newer frame is already waiting (``newer_frame_waiting``), that one is
        localised first and this map update done after it. Returns what the frame gave, map and failure
        of both halves included."""
        t0, c0 = self.clock_ns(), self.cpu_clock_ns()
        located = self.pipeline.localise(frame, settle=not self._deferred)
        t1, c1 = self.clock_ns(), self.cpu_clock_ns()
        assert located is not None, "on_frame takes pictures"
        latency_ms = ((t1 - frame.stamp_ns) if self.latency_from_stamp else (t1 - t0)) / 1e6
        compute_ms, compute_cpu_ms = (t1 - t0) / 1e6, (c1 - c0) / 1e6
        est = located.estimate
        # each message is encoded once, then published and logged as the same bytes
        pose = None if est is None else wire.encode_pose(self.drone, est, latency_ms, compute_ms, compute_cpu_ms)
        if self.publisher and pose is not None:
            self.publisher.pose(pose)
        # A newer frame already waiting goes first and this frame's map update after it (once: the next
        # frame's map update is done with this one's whatever comes), so it does not wait for iSAM2.
        defer = located.failure is None and not self._deferred and self.newer_frame_waiting(frame.stamp_ns)
        self._deferred = defer
        update = MapUpdate(None, None) if defer or located.failure is not None else self.pipeline.update_map()
        t2 = self.clock_ns()
        result = StepResult(located.detections, est, update.map, located.failure or update.failure)
        if result.failure is not None:
            self._failure = (t2, str(result.failure))
            if self.flight_log is not None:
                self.flight_log.write_json(
                    "/slam/failure",
                    frame.stamp_ns,
                    {"message": str(result.failure)},
                    "tellonav.failure",
                    {"type": "object"},
                )
            self.publish_health(t2)
        detections = wire.encode_detections(self.drone, result.detections)
        new_map = None if result.map is None else wire.encode_map(self.drone, result.map)
        if self.publisher:
            self.publisher.detections(detections)
            if new_map is not None:
                self.publisher.map(new_map)
        if self.flight_log is not None:
            self._log(result, detections, pose, new_map)
        self.stats.add(frame.stamp_ns, latency_ms, est is not None, compute_ms, compute_cpu_ms)
        status = self._status()
        # once a second, and at once when the status changes (the controller acts on "lost")
        if t2 - self._last_health_ns >= HEALTH_PERIOD_NS or status != self._last_status:
            self._last_health_ns = t2
            if status != self._last_status:
                log.info("%s: localisation %s", self.drone, status)
            self._last_status = status
            self.publish_health(t2)
        return result

    def _log(self, result: StepResult, detections: bytes, pose: bytes | None, new_map: bytes | None) -> None:
        fl = self.flight_log
        est = result.estimate
        if est is not None and pose is not None:
            fl.write_pose("/slam/world_T_body", est.stamp_ns, "world", est.world_T_body)
            fl.write_pose("/slam/world_T_cam", est.stamp_ns, "world", est.world_T_cam)
            fl.write_json_bytes("/slam/pose", est.stamp_ns, pose, "tellonav.pose", {"type": "object"})
        if new_map is not None:
            fl.write_json_bytes("/slam/map", result.detections.stamp_ns, new_map, "tellonav.map", {"type": "object"})
        fl.write_json_bytes(
            "/slam/detections", result.detections.stamp_ns, detections, "tellonav.detections", {"type": "object"}
        )
        if self._scene is not None:
            self._scene.on_frame(result.detections, est if pose is not None else None, result.map)

    def health(self, now_ns: int, status: str | None = None, message: str = "") -> wire.Health:
        st = self.stats
        if status is None and self._failure is not None and now_ns - self._failure[0] < DEGRADED_FOR_NS:
            status, message = "degraded", self._failure[1]
        velocity_trusted = self.pipeline.velocity_trusted
        if status is None:
            status = self._status()
            if status == "lost":
                message = message or "no marker localised the drone for the last second"
            if not message and not velocity_trusted:
                message = "the Tello's velocity disagrees with the camera: not used (see --no-velocity)"
        state_age = None if self._last_state is None else (now_ns - self._last_state.stamp_ns) / 1e9
        return wire.Health(
            self.drone,
            now_ns,
            status,
            message,
            st.frames,
            st.localised,
            st.percentile(50),
            st.percentile(99),
            st.fps(),
            state_age,
            velocity_trusted,
            st.skipped,
        )

    def _status(self) -> str:
        """searching (never localised), lost (not for LOST_AFTER_NS of frames) or ok; degraded aside."""
        st = self.stats
        if st.last_localised_ns is None:
            return "searching"
        if st.frame_stamps and st.frame_stamps[-1] - st.last_localised_ns > LOST_AFTER_NS:
            return "lost"
        return "ok"

    def publish_health(self, now_ns: int, status: str | None = None, message: str = "") -> None:
        data = wire.encode_health(self.health(now_ns, status, message))
        if self.publisher:
            self.publisher.health(data)
        if self.flight_log is not None:  # the flight's latency and skipped frames, for the benchmarks
            self.flight_log.write_json_bytes("/slam/health", now_ns, data, "tellonav.health", {"type": "object"})

    def run(self, source: Iterator[InputFrame], stop: threading.Event | None = None) -> None:
        """Every item of ``source`` in turn. Python's cyclic garbage collector runs between items
        (``GarbageBetweenFrames``), not wherever an allocation inside a frame's localisation trips it."""
        garbage = GarbageBetweenFrames(self.clock_ns)
        try:
            for item in source:
                if stop is not None and stop.is_set():
                    break
                if item.state is not None:
                    self.on_state(item.state)
                if item.image is not None:
                    self.on_frame(item)
                garbage.collect()
        finally:
            garbage.close()


class GarbageBetweenFrames:
    """Python's cyclic garbage collector, off the frame's path: automatic collection is off while it
    lives and ``collect`` (called between frames) does what the collector would have done by then, the
    youngest generations by their thresholds, a full collection at most every ``FULL_GC_PERIOD_NS``.
    What exists when it starts (modules, gtsam, zenoh, the pipeline) is never garbage: it is frozen out
    of the collections, so a full one scans only what the flight added (a full collection took 170 ms
    with these 66 000 objects in, on a loaded machine). ``close`` turns automatic collection back on."""

    def __init__(self, clock_ns: Callable[[], int]) -> None:
        self._clock_ns = clock_ns
        self._was_enabled = gc.isenabled()
        self._last_full_ns = clock_ns()
        gc.freeze()
        gc.disable()

    def collect(self) -> int | None:
        """The generation collected now, or None."""
        counts, thresholds = gc.get_count(), gc.get_threshold()
        now = self._clock_ns()
        if counts[2] >= thresholds[2] and now - self._last_full_ns >= FULL_GC_PERIOD_NS:
            self._last_full_ns = now
            gc.collect(2)
            return 2
        for generation in (1, 0):
            if counts[generation] >= thresholds[generation]:
                gc.collect(generation)
                return generation
        return None

    def close(self) -> None:
        if self._was_enabled:
            gc.enable()


class ControllerGuard:
    """Stops the drone when the controller's liveliness token disappears while it flies.

    A real Tello keeps flying its last rc setpoint until the next command (its own auto-land comes only
    after 15 s of silence), so a controller that freezes (SIGSTOP, a hung machine) or dies mid-flight
    would leave it drifting. This process has its own link to the drone, so it sends ``rc 0 0 0 0``
    (neutral sticks: hover) three times, 50 ms apart, and nothing else: the Tello's 15 s auto-land
    then lands it, unless the controller comes back first. It never sends a flight command.
    """

    def __init__(
        self, session: Any, drone: str, send_no_reply: Any, latest_state: Any, flight_log: Any | None = None
    ) -> None:
        self.drone = drone
        self._send = send_no_reply
        self._latest_state = latest_state
        self._flight_log = flight_log
        self.present = False  # the controller's token: seen and not yet gone
        self.interventions = 0  # times it sent rc 0 0 0 0
        self._sub = session.liveliness().declare_subscriber(
            topic(drone, "alive/control"), self._on_sample, history=True
        )

    def _on_sample(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self.present = True
            return
        was_present, self.present = self.present, False
        state = self._latest_state()
        if not was_present or state is None or is_on_ground(state):
            return
        try:
            for i in range(3):
                self._send("rc 0 0 0 0")
                if i < 2:
                    time.sleep(0.05)
        except Exception as e:  # the link may be closing; the drone's own auto-land remains
            log.error("controller gone in flight, and rc 0 0 0 0 could not be sent: %s", e)
            return
        self.interventions += 1
        log.warning(
            "the controller of %s disappeared in flight: sent rc 0 0 0 0 (hover; the Tello lands "
            "itself after 15 s without commands)",
            self.drone,
        )
        if self._flight_log is not None:
            self._flight_log.write_json(
                "/slam/guard",
                time.monotonic_ns(),
                {"event": "controller gone in flight", "sent": "rc 0 0 0 0"},
                "tellonav.guard",
                {"type": "object"},
            )

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception as e:  # closing must not hide why the service stopped
            log.debug("undeclare failed: %s", e)
