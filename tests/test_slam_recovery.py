"""A failing estimator does not take the pose away: the pipeline restarts it on the last map."""

from __future__ import annotations

import numpy as np
import pytest
from test_slam_estimator import CAM, floor_path, frames_for, state_for, u9

from slam.detect import DetectorConfig
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.inputs import InputFrame
from slam.pipeline import SlamPipeline
from slam.service import SlamService
from tellonav.errors import EstimatorError
from tellonav.sim.render import Renderer, RenderOptions


def test_the_pipeline_restarts_a_failed_estimator_on_its_last_map() -> None:
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.02), seed=21)
    pipe = SlamPipeline(CAM, DetectorConfig(dictionary=course.dictionary), EstimatorConfig())
    service = SlamService(pipe, None, clock_ns=lambda: 0)
    half = len(frames) // 2
    for fd, wTc in frames[:half]:
        pipe.step(InputFrame(fd.stamp_ns, state=state_for(wTc, fd.stamp_ns)))
        pipe.step(InputFrame(fd.stamp_ns, detections=fd))
    before = pipe.current_map()
    first = pipe.estimator
    assert len(before.markers) >= 4

    def boom(*_args, **_kw):
        raise RuntimeError("Indeterminant linear system detected while working near variable 7710162562438676485")

    # what gtsam raises inside iSAM2 on a degenerate system: the service's map update is where iSAM2 runs
    first.update = first.update_map = boom
    fd, wTc = frames[half]
    image = Renderer(course, CAM, RenderOptions()).render(wTc, np.random.default_rng(3))
    result = service.on_frame(InputFrame(fd.stamp_ns, image=image))
    assert result.detections.detections and isinstance(result.failure, EstimatorError)
    # the frame was localised (and its pose published) before its map update failed
    assert result.estimate is not None and result.estimate.world_T_cam.distance_to(wTc) < 0.02
    assert f"at stamp {fd.stamp_ns} ns" in str(result.failure) and "Indeterminant" in str(result.failure)
    assert f"last map ({len(before.markers)} markers)" in str(result.failure)
    assert isinstance(result.failure.__cause__, RuntimeError) and pipe.failures == [result.failure]
    assert isinstance(pipe.estimator, MarkerSlam) and pipe.estimator is not first
    # the service reports it as degraded, with the reason, for a while
    h = service.health(1_000_000_000)
    assert h.status == "degraded" and "restarted on the last map" in h.message
    assert service.health(20_000_000_000).status != "degraded"

    # the flight goes on in the same world, and the markers still to come are mapped
    errs = []
    for fd, wTc in frames[half + 1 :]:
        pipe.step(InputFrame(fd.stamp_ns, state=state_for(wTc, fd.stamp_ns)))
        r = pipe.step(InputFrame(fd.stamp_ns, detections=fd))
        assert r.failure is None
        if r.estimate is not None:
            errs.append(r.estimate.world_T_cam.distance_to(wTc))
    assert len(errs) > 0.9 * (len(frames) - half - 1) and float(np.median(errs)) < 0.02
    after = pipe.current_map()
    assert set(before.ids) <= set(after.ids) and len(after.ids) > len(before.ids)
    for m in before.markers:
        assert after.marker(m.marker_id).world_T_marker.distance_to(m.world_T_marker) < 0.01


def test_offline_the_failure_is_raised() -> None:
    course = u9()
    fd, _ = frames_for(course, floor_path(course), seed=22)[0]
    pipe = SlamPipeline(CAM, DetectorConfig(dictionary=course.dictionary), EstimatorConfig(), recover=False)

    def boom(*_args, **_kw):
        raise RuntimeError("gtsam failed")

    pipe.estimator.update = boom
    with pytest.raises(RuntimeError, match="gtsam failed"):
        pipe.step(InputFrame(fd.stamp_ns, detections=fd))


def _detection_inputs(seed: int):
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.03), seed=seed)
    return [InputFrame(fd.stamp_ns, detections=fd) for fd, _ in frames]


def test_map_build_names_the_frame_where_gtsam_failed(monkeypatch) -> None:
    from slam.build import BuildConfig, build_map

    inputs = _detection_inputs(23)
    real = MarkerSlam.update
    calls = []

    def failing(self, frame, state=None):
        calls.append(frame.stamp_ns)
        if len(calls) == 7:
            raise RuntimeError("\nIndeterminate linear system detected while working near variable\n42.\n\nThrown when")
        return real(self, frame, state)

    monkeypatch.setattr(MarkerSlam, "update", failing)
    with pytest.raises(EstimatorError, match=r"failed on frame 7 \(stamp \d+ ns\): Indeterminate linear system"):
        build_map(inputs, CAM, BuildConfig(dictionary=u9().dictionary))


def test_map_build_falls_back_to_the_incremental_map_when_the_batch_fails(monkeypatch) -> None:
    from slam.build import BuildConfig, build_map

    def failing(self, *args, **kw):
        raise RuntimeError("Indeterminate linear system detected while working near variable 7.")

    monkeypatch.setattr(MarkerSlam, "batch_optimize", failing)
    result = build_map(_detection_inputs(24), CAM, BuildConfig(dictionary=u9().dictionary))
    assert result.summary.method.startswith("isam2 (the batch optimisation failed: Indeterminate")
    assert len(result.map.markers) >= 4 and result.trajectory
