"""What the SLAM service adds to its flight log so Foxglove's 3-D and Image panels show the flight as is.

Per localised frame: ``/tf`` world -> body (the estimate) and the trajectory (decimated). When the map
changes: ``/tf`` world -> marker<id> for every marker and the ``/slam/markers`` scene (not on other
frames: a 50-marker map is ~10 kB). Once a second of frame stamps, from the first frame on: the camera's
calibration beside the video, and ``/tf`` body -> cam, so a viewer that joins late or seeks gets both
within a second (with every frame they would cost ~15 kB/s for nothing new). Messages are built in
tellonav/log/scene.py and go through the flight log writer, whose mirror serves the same bytes live.
"""

from __future__ import annotations

from typing import Any

from slam.types import FrameDetections, MapEstimate, PoseEstimate
from tellonav.camera import CameraModel
from tellonav.log import topics
from tellonav.log.scene import (
    MarkerPose,
    TrajectoryDecimator,
    camera_calibration,
    marker_scene,
    marker_transforms,
)

CALIBRATION_PERIOD_NS = 1_000_000_000


class SlamScene:
    """Writes the scene messages into ``flight_log`` (a FlightLogWriter); ``camera`` as the pipeline's."""

    def __init__(self, flight_log: Any, camera: CameraModel) -> None:
        self._log = flight_log
        self._camera = camera
        self._trajectory = TrajectoryDecimator()
        self._last_calibration_ns: int | None = None

    def on_frame(self, detections: FrameDetections, estimate: PoseEstimate | None, new_map: MapEstimate | None) -> None:
        stamp = detections.stamp_ns
        if self._last_calibration_ns is None or stamp - self._last_calibration_ns >= CALIBRATION_PERIOD_NS:
            self._last_calibration_ns = stamp
            camera = self._camera
            if not camera.width or not camera.height:
                camera = camera.with_size(*detections.image_size)
            self._log.write_proto(topics.CAMERA_CALIBRATION, stamp, camera_calibration(stamp, camera, "cam"))
            self._log.write_transform(topics.TF, stamp, "body", "cam", camera.body_T_cam)
        if new_map is not None:
            markers = tuple(MarkerPose(m.marker_id, m.size_m, m.world_T_marker) for m in new_map.markers)
            for tf in marker_transforms(stamp, markers):
                self._log.write_proto(topics.TF, stamp, tf)
            self._log.write_proto(topics.SLAM_MARKERS, stamp, marker_scene(stamp, markers))
        if estimate is not None:
            est_stamp = estimate.stamp_ns
            self._log.write_transform(topics.TF, est_stamp, "world", "body", estimate.world_T_body)
            trajectory = self._trajectory.add(est_stamp, estimate.world_T_body)
            if trajectory is not None:
                self._log.write_proto(topics.SLAM_TRAJECTORY, est_stamp, trajectory)
