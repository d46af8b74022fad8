"""Detection plus estimation, one input at a time: the one pipeline the live service, map build and the
lock-step flights go through. Pure: the caller brings images, stamps and states.

``SlamPipeline.step`` takes the one event type, ``slam.inputs.InputFrame``: a Tello state (kept for
the next frame), a picture (detected here), or a set of detections (another detector's CSV, or pictures
detected ahead on other threads). A picture or a detection set goes through the estimator, chosen by
method name (``Estimator``: ``MarkerSlam`` or ``ChainSlam``), and comes back as a ``StepResult``.
The live service splits a step in two, ``localise`` (the pose, published at once) and ``update_map``
(iSAM2 and the new map), so the graph's work is off the frame-to-pose path; the sum is ``step``.

A drone in the air needs its pose more than a perfect graph: if the iSAM2 estimator throws (gtsam can,
on an indeterminate system), the pipeline (``recover``) keeps the last map it gave out, starts a fresh
estimator that holds that map as its prior (same world frame, still mapping), and reports the failure
in the frame's ``StepResult.failure``, so the service can say it is degraded. Offline it raises.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Protocol

from slam.chain import ChainConfig, ChainSlam
from slam.detect import DetectorConfig, MarkerDetector
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.inputs import InputFrame
from slam.types import FrameDetections, MapEstimate, PoseEstimate
from tellonav.camera import CameraModel
from tellonav.errors import ConfigError, EstimatorError, failure_reason
from tellonav.messages import TelloState

METHODS = ("isam2", "chain")


class Estimator(Protocol):
    """What the pipeline and map build ask of an estimator, frame by frame and at the end."""

    @property
    def map_version(self) -> int:
        """Grows each time the map changes."""
        ...

    @property
    def velocity_trusted(self) -> bool | None:
        """False once the state's velocity disagreed with the camera; None when it is never used."""
        ...

    @property
    def corner_sigma_px(self) -> float | None:
        """The corner noise the estimator weighs corners with (px); None when it weighs none."""
        ...

    @property
    def rejections(self) -> Mapping[tuple[int, str], int]:
        """Frames in which a detection was not used, per ``(marker_id, reason)``."""
        ...

    def update(self, frame: FrameDetections, state: TelloState | None = None) -> PoseEstimate | None:
        """One frame: the pose in ``world``, or None."""
        ...

    def current_map(self) -> MapEstimate:
        """The marker map in ``world``."""
        ...

    def resolve_pending(self) -> tuple[int, ...]:
        """Map what waits for further views when none will come (a single photo); the ids added."""
        ...


def make_estimator(camera: CameraModel, config: EstimatorConfig, method: str) -> Estimator:
    """``MarkerSlam`` for ``isam2``; ``ChainSlam`` (the thesis's chain: from the first marker it sees,
    re-expressed in the origin's frame once it is placed) for ``chain``."""
    if method == "isam2":
        return MarkerSlam(camera, config)
    if method == "chain":
        return ChainSlam(
            camera,
            ChainConfig(origin_id=config.origin_id, origin_mount=config.origin_mount, dictionary=config.dictionary),
        )
    raise ConfigError(f"method {method!r}: one of {', '.join(METHODS)}")


@dataclass(frozen=True, eq=False)
class StepResult:
    """What one picture or detection set gave: its detections, the pose (or None), the new map when
    this frame changed it (and the pipeline gives maps), and the estimator's failure it recovered from."""

    detections: FrameDetections
    estimate: PoseEstimate | None
    map: MapEstimate | None
    failure: EstimatorError | None = None


@dataclass(frozen=True, eq=False)
class MapUpdate:
    """What a located frame's map update gave (``SlamPipeline.update_map``): the frame's pose as the
    update settled it (None when nothing waited), the new map when it changed (and the pipeline gives
    maps), and the estimator's failure it recovered from."""

    estimate: PoseEstimate | None
    map: MapEstimate | None
    failure: EstimatorError | None = None


class SlamPipeline:
    """``MarkerDetector`` followed by the ``method``'s estimator; ``step`` per input (see the module).

    ``maps``: each frame that changes the map returns it (``StepResult.map``, ``last_map``), as the live
    service publishes it; map build, which takes the map once at the end, turns it off (each map costs
    a marginal covariance per marker). ``recover`` (isam2 only) restarts a failed estimator on
    ``last_map`` instead of raising."""

    def __init__(
        self,
        camera: CameraModel,
        detector: DetectorConfig,
        estimator: EstimatorConfig,
        method: str = "isam2",
        recover: bool = True,
        maps: bool = True,
    ) -> None:
        self.camera = camera
        self.method = method
        self.recover = recover and method == "isam2"
        self.maps = maps
        self._estimator_config = estimator
        self.estimator: Estimator = make_estimator(camera, estimator, method)
        self.detector = MarkerDetector(detector)
        self.failures: list[EstimatorError] = []
        self.last_map: MapEstimate | None = None  # the newest map a step returned (kept across restarts)
        self.state: TelloState | None = None  # the newest state: the next frame's
        self._map_version_given = -1
        self._stamp_ns = 0  # the frame localise last took: a failed map update is reported at its stamp

    @property
    def velocity_trusted(self) -> bool:
        """Whether the estimator still uses (or would use) the state's velocity."""
        return self.estimator.velocity_trusted is not False

    def step(self, item: InputFrame) -> StepResult | None:
        """One input: a state is kept for the next frame (None returned); a picture is detected, and it
        or a detection set estimated."""
        frame = self._frame(item)
        if frame is None:
            return None
        try:
            estimate = self.estimator.update(frame, self.state)
            new_map = self._new_map()
        except Exception as e:  # any estimator failure: see the module docstring
            if not self.recover:
                raise
            return StepResult(frame, None, None, self._restart(frame.stamp_ns, e))
        return StepResult(frame, estimate, new_map)

    def localise(self, item: InputFrame, settle: bool = True) -> StepResult | None:
        """``step`` up to the pose, for a live caller that publishes it at once and then calls
        ``update_map``: with the isam2 estimator only its fast half (``MarkerSlam.localise``: no gtsam),
        so the result's map is None; another estimator does its whole update here. ``settle=False``: the
        previous frame's map update, if the caller left it out, waits behind this one."""
        frame = self._frame(item)
        if frame is None:
            return None
        self._stamp_ns = frame.stamp_ns
        try:
            if isinstance(self.estimator, MarkerSlam):
                estimate = self.estimator.localise(frame, self.state, settle)
            else:
                estimate = self.estimator.update(frame, self.state)
        except Exception as e:  # any estimator failure: see the module docstring
            if not self.recover:
                raise
            return StepResult(frame, None, None, self._restart(frame.stamp_ns, e))
        return StepResult(frame, estimate, None)

    def update_map(self) -> MapUpdate:
        """The rest of ``step`` for the frame ``localise`` last took: the estimator's map update
        (``MarkerSlam.update_map``: iSAM2) and the new map when it changed."""
        try:
            settled = self.estimator.update_map() if isinstance(self.estimator, MarkerSlam) else None
            return MapUpdate(settled, self._new_map())
        except Exception as e:  # any estimator failure: see the module docstring
            if not self.recover:
                raise
            return MapUpdate(None, None, self._restart(self._stamp_ns, e))

    def _frame(self, item: InputFrame) -> FrameDetections | None:
        """A state is kept for the next frame (None); a picture is detected; a detection set is as it is."""
        if item.state is not None:
            self.state = item.state
        if item.detections is not None:
            return item.detections
        if item.image is not None:
            return self.detector.detect(item.image, self.camera, item.stamp_ns)
        return None

    def _new_map(self) -> MapEstimate | None:
        """The map when it changed since the last one given (and the pipeline gives maps), else None."""
        if not self.maps or self.estimator.map_version == self._map_version_given:
            return None
        self._map_version_given = self.estimator.map_version
        self.last_map = self.estimator.current_map()
        return self.last_map

    def _restart(self, stamp_ns: int, cause: Exception) -> EstimatorError:
        prior = self.last_map if self.last_map is not None and self.last_map.markers else None
        kept = f"restarted on the last map ({len(prior.markers)} markers)" if prior else "restarted empty"
        reason = f"{type(cause).__name__}: {failure_reason(cause)}"
        err = EstimatorError(f"estimator failed at stamp {stamp_ns} ns ({reason}); {kept}")
        err.__cause__ = cause
        self.failures.append(err)
        config = replace(self._estimator_config, prior_map=prior, keep_mapping=True)
        self.estimator = MarkerSlam(self.camera, config)
        self._map_version_given = -1
        return err

    def current_map(self) -> MapEstimate:
        return self.estimator.current_map()

    def batch_optimize(self, frame_covariances: bool = True) -> tuple[MapEstimate, list[PoseEstimate]]:
        """The isam2 estimator's batch (``MarkerSlam.batch_optimize``) over every frame so far."""
        if not isinstance(self.estimator, MarkerSlam):
            raise EstimatorError(f"method {self.method!r} has no batch optimisation")
        return self.estimator.batch_optimize(frame_covariances=frame_covariances)
