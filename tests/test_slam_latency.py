"""Live latency (issue 11): the newest frame only, the pose before the map's update, and the figures in health.

Deterministic: the frames come from a stand-in for the driver's newest-frame slot and seeded projections
of the u9 course, not from sockets or a clock.
"""

from __future__ import annotations

import gc
import itertools
import json
import threading
from dataclasses import dataclass

import numpy as np
from test_slam_estimator import CAM, floor_path, frames_for, state_for, u9

from slam import wire
from slam.detect import DetectorConfig
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.inputs import InputFrame
from slam.pipeline import SlamPipeline
from slam.service import FULL_GC_PERIOD_NS, GarbageBetweenFrames, SlamService, Stats
from slam.sources import live_source
from tellonav.messages import VideoFrame


class NewestFrameSlot:
    """The driver's contract (``VideoReceiver``): every picture is decoded, only the newest is kept."""

    def __init__(self) -> None:
        self.latest: VideoFrame | None = None

    def decoded(self, frame: VideoFrame) -> None:
        self.latest = frame

    def wait_frame(self, after_index: int = -1, timeout_s: float = 1.0) -> VideoFrame | None:
        latest = self.latest
        return latest if latest is not None and latest.index > after_index else None


@dataclass
class FakeTello:
    frames: NewestFrameSlot
    state: object = None

    def check(self) -> None:
        pass


class RecordingPublisher:
    """What the service sends, in order."""

    drone = "t1"

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def __getattr__(self, kind: str):
        return lambda data: self.sent.append((kind, data))


def record_map_updates(pipe: SlamPipeline) -> list[str]:
    """A list that gets "update_map" each time the service calls the pipeline's map update."""
    order: list[str] = []
    update_map = pipe.update_map

    def recorded_update_map():
        order.append("update_map")
        return update_map()

    pipe.update_map = recorded_update_map  # type: ignore[method-assign]
    return order


def test_a_burst_of_frames_is_skipped_to_the_newest_and_counted_in_health() -> None:
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.03), seed=41)[:40]
    by_stamp = {fd.stamp_ns: (fd, wTc) for fd, wTc in frames}
    pipe = SlamPipeline(CAM, DetectorConfig(dictionary=course.dictionary), EstimatorConfig())
    publisher = RecordingPublisher()
    ticks = itertools.count(0, 50_000_000)  # each reading of the clock 50 ms on: every step takes 50 ms
    cpu_ticks = itertools.count(0, 20_000_000)  # ... of which 20 ms on the service's thread
    service = SlamService(
        pipe, publisher, clock_ns=lambda: next(ticks), latency_from_stamp=False,  # type: ignore[arg-type]
        cpu_clock_ns=lambda: next(cpu_ticks),
    )
    slot = NewestFrameSlot()
    source = live_source(FakeTello(slot), threading.Event(), on_skipped=service.stats.skip)
    image = np.zeros((2, 2, 3), np.uint8)  # the service estimates the frame's detections, looked up by stamp
    # frames 0-9 one at a time, then 10-29 decoded while the service was busy with 9, then 30-39 singly
    estimated = []
    for group in [[i] for i in range(10)] + [list(range(10, 30))] + [[i] for i in range(30, 40)]:
        for i in group:
            slot.decoded(VideoFrame(frames[i][0].stamp_ns, i, image))
        item = next(source)
        fd, wTc = by_stamp[item.stamp_ns]
        service.on_state(state_for(wTc, fd.stamp_ns))
        service.on_frame(InputFrame(fd.stamp_ns, detections=fd))
        estimated.append(frames.index((fd, wTc)))
    assert estimated == list(range(10)) + [29] + list(range(30, 40))  # never 10-28: no backlog
    assert service.stats.skipped == 19 and service.stats.frames == 21
    h = wire.decode_health(wire.encode_health(service.health(1_000_000_000)))
    assert h.frames_skipped == 19 and h.frames == 21
    assert h.latency_ms_median == h.latency_ms_p99 == 50.0
    published = [wire.decode_health(d) for kind, d in publisher.sent if kind == "health"]
    assert published and published[-1].frames_skipped == 19
    # each pose says what its frame cost on the wall clock and in the thread's CPU time
    poses = [json.loads(d) for kind, d in publisher.sent if kind == "pose"]
    assert poses and all(p["compute_ms"] == 50.0 and p["compute_cpu_ms"] == 20.0 for p in poses)
    assert abs(service.stats.compute.percentile(99) - 50.05) < 1e-9  # the 0.1 ms bin's middle
    assert abs(service.stats.compute_cpu.percentile(99) - 20.05) < 1e-9


def test_the_pose_goes_out_before_the_map_update_and_the_map_after_it() -> None:
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.03), seed=42)[:30]
    pipe = SlamPipeline(CAM, DetectorConfig(dictionary=course.dictionary), EstimatorConfig())
    publisher = RecordingPublisher()
    service = SlamService(pipe, publisher, clock_ns=lambda: 0)  # type: ignore[arg-type]
    order = record_map_updates(pipe)
    for fd, wTc in frames:
        service.on_state(state_for(wTc, fd.stamp_ns))
        n = len(publisher.sent)
        service.on_frame(InputFrame(fd.stamp_ns, detections=fd))
        order[-1:-1] = [kind for kind, _ in publisher.sent[n:] if kind == "pose"]  # published before the update
        order += [kind for kind, _ in publisher.sent[n:] if kind == "map"]
    assert order.count("update_map") == len(frames) and order.count("pose") > 20 and order.count("map") >= 3
    for i, kind in enumerate(order):
        if kind == "pose":
            assert order[i + 1] == "update_map"
        if kind == "map":
            assert order[i - 1] in ("update_map", "map")


def test_localise_then_update_map_is_update() -> None:
    """The split changes nothing in the estimate: the same map and the same settled poses; a frame's
    pose from ``localise`` is the settled one except on keyframes (before iSAM2 moved it)."""
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.03), seed=43)
    whole, split = MarkerSlam(CAM), MarkerSlam(CAM)
    keyframes = differ = 0
    for fd, wTc in frames:
        state = state_for(wTc, fd.stamp_ns)
        settled = whole.update(fd, state)
        located = split.localise(fd, state)
        after = split.update_map()
        assert (settled is None) == (located is None)
        if settled is None:
            continue
        final = located if after is None else after
        assert np.array_equal(final.world_T_cam.matrix(), settled.world_T_cam.matrix())
        keyframes += settled.keyframe
        if not settled.keyframe:
            assert np.array_equal(located.world_T_cam.matrix(), settled.world_T_cam.matrix())
        elif located.world_T_cam.distance_to(settled.world_T_cam) > 0:
            differ += 1
            assert located.world_T_cam.distance_to(settled.world_T_cam) < 0.03  # about 1 cm here
    assert keyframes >= 5 and differ >= 1
    a, b = whole.current_map(), split.current_map()
    assert a.ids == b.ids and len(a.ids) == len(course.markers)
    for m in a.markers:
        assert np.array_equal(m.world_T_marker.matrix(), b.marker(m.marker_id).world_T_marker.matrix())


def test_the_whole_runs_percentiles_come_from_a_bounded_histogram() -> None:
    rng = np.random.default_rng(44)
    latencies = np.concatenate([rng.gamma(4.0, 2.0, 5000), rng.uniform(40, 90, 60)])
    st = Stats(window=300)
    for i, ms in enumerate(latencies):
        st.add(i * 33_000_000, float(ms), True)
    for q in (50, 90, 99):
        assert abs(st.run_percentile(q) - np.percentile(latencies, q)) < 0.2
    assert abs(st.percentile(50) - np.percentile(latencies[-300:], 50)) < 1e-9  # health's window
    st.add(0, 1e6, True)  # beyond the last bin: counted there, not lost
    assert st.run_percentile(100) > 1000


def test_garbage_is_collected_between_frames_not_inside_them() -> None:
    now = [0]
    enabled = gc.isenabled()
    garbage = GarbageBetweenFrames(lambda: now[0])
    try:
        assert not gc.isenabled()
        gc.collect(0)
        assert garbage.collect() is None or gc.get_count()[0] < gc.get_threshold()[0]
        cycles = []
        for _ in range(2 * gc.get_threshold()[0]):  # garbage with cycles: only a collection frees it
            a: list = []
            a.append(a)
            cycles.append(a)
        del cycles, a
        assert gc.get_count()[0] >= gc.get_threshold()[0]  # nothing collected it on the way
        assert garbage.collect() in (0, 1)
        assert gc.get_count()[0] < gc.get_threshold()[0]
        while gc.get_count()[2] < gc.get_threshold()[2]:  # the young collections that make a full one due
            gc.collect(1)
        assert garbage.collect() is None  # due, but a full one waits for its period
        now[0] = FULL_GC_PERIOD_NS
        # a full collection empties every generation (another thread may have allocated since: gen 0)
        assert garbage.collect() == 2 and gc.get_count()[1:] == (0, 0)
    finally:
        garbage.close()
    assert gc.isenabled() == enabled


def test_the_service_run_collects_outside_the_frames_and_restores_the_collector() -> None:
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.03), seed=45)[:10]
    pipe = SlamPipeline(CAM, DetectorConfig(dictionary=course.dictionary), EstimatorConfig())
    service = SlamService(pipe, None, clock_ns=lambda: 0)
    seen = []
    localise = pipe.localise

    def watched(item, settle=True):
        seen.append(gc.isenabled())
        return localise(item, settle)

    pipe.localise = watched  # type: ignore[method-assign]
    enabled = gc.isenabled()
    image = np.zeros((2, 2, 3), np.uint8)  # run() estimates pictures; the detections stand in for detection
    service.run(iter([InputFrame(fd.stamp_ns, image=image, detections=fd) for fd, _ in frames]))
    assert seen == [False] * 10 and service.stats.frames == 10
    assert gc.isenabled() == enabled


def test_a_newer_frame_waiting_goes_before_the_map_update_of_the_one_before() -> None:
    """Live, a frame that found a newer one waiting leaves its map update to be done after that one's
    pose; at most one waits, and the map comes out as it does in order."""
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.03), seed=46)
    in_order = SlamPipeline(CAM, DetectorConfig(dictionary=course.dictionary), EstimatorConfig())
    pipe = SlamPipeline(CAM, DetectorConfig(dictionary=course.dictionary), EstimatorConfig())
    publisher = RecordingPublisher()
    waiting = {fd.stamp_ns for k, (fd, _) in enumerate(frames) if k % 3 == 0}  # a newer frame is there already
    service = SlamService(pipe, publisher, clock_ns=lambda: 0, newer_frame_waiting=lambda ns: ns in waiting)  # type: ignore[arg-type]
    order = record_map_updates(pipe)
    for fd, wTc in frames:
        for p in (in_order, pipe):
            p.step(InputFrame(fd.stamp_ns, state=state_for(wTc, fd.stamp_ns)))
        in_order.step(InputFrame(fd.stamp_ns, detections=fd))
        service.on_frame(InputFrame(fd.stamp_ns, detections=fd))
        assert len(pipe.estimator._pending) <= 1  # type: ignore[attr-defined]
    deferred = sum(1 for k in range(len(frames)) if k % 3 == 0)
    assert order.count("update_map") == len(frames) - deferred
    pipe.update_map()
    poses = [wire.decode_pose(d).estimate for kind, d in publisher.sent if kind == "pose"]
    truth = {fd.stamp_ns: wTc for fd, wTc in frames}
    errors = [p.world_T_cam.distance_to(truth[p.stamp_ns]) for p in poses]
    assert len(poses) > 0.9 * len(frames) and float(np.median(errors)) < 0.01
    a, b = in_order.current_map(), pipe.current_map()
    assert a.ids == b.ids and len(a.ids) == len(course.markers)
    for m in a.markers:
        assert m.world_T_marker.distance_to(b.marker(m.marker_id).world_T_marker) < 0.01
