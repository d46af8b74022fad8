"""Detection plus estimation for one frame at a time. Pure: the caller brings images, stamps and state.

This is what the live service and the offline builder share: pick the estimator by method name,
keep the newest Tello state for the next frame, and say when the map has changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.chain import ChainConfig, ChainSlam
from slam.detect import DetectorConfig, MarkerDetector
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.types import FrameDetections, MapEstimate, PoseEstimate
from tellonav.camera import CameraModel
from tellonav.errors import ConfigError
from tellonav.messages import TelloState

METHODS = ("isam2", "chain")


@dataclass(frozen=True, eq=False)
class StepResult:
    detections: FrameDetections
    estimate: PoseEstimate | None
    map: MapEstimate | None  # the new map when this frame changed it, else None


class SlamPipeline:
    """``MarkerDetector`` followed by ``MarkerSlam`` (``method="isam2"``) or ``ChainSlam`` (``"chain"``)."""

    def __init__(
        self,
        camera: CameraModel,
        detector: DetectorConfig,
        estimator: EstimatorConfig,
        method: str = "isam2",
    ) -> None:
        if method not in METHODS:
            raise ConfigError(f"method {method!r}: one of {', '.join(METHODS)}")
        self.camera = camera
        self.method = method
        self.detector = MarkerDetector(detector)
        if method == "isam2":
            self.estimator: MarkerSlam | ChainSlam = MarkerSlam(camera, estimator)
        else:
            chain = ChainConfig(
                origin_id=estimator.origin_id, origin_mount=estimator.origin_mount, dictionary=estimator.dictionary
            )
            self.estimator = ChainSlam(camera, chain)
        self._map_version_published = -1
        self.state: TelloState | None = None

    def on_state(self, state: TelloState) -> None:
        self.state = state

    def process_image(self, image: np.ndarray, stamp_ns: int) -> StepResult:
        return self.process_detections(self.detector.detect(image, self.camera, stamp_ns))

    def process_detections(self, frame: FrameDetections) -> StepResult:
        estimate = self.estimator.update(frame, self.state)
        new_map = None
        if self.estimator.map_version != self._map_version_published:
            self._map_version_published = self.estimator.map_version
            new_map = self.estimator.current_map()
        return StepResult(frame, estimate, new_map)

    def current_map(self) -> MapEstimate:
        return self.estimator.current_map()
