"""Foxglove messages that make a flight log (and the live view) a 3-D scene without any panel set-up.

Pure: builds protobuf messages from the map, the camera and poses; no I/O, no clock (``stamp_ns`` is
the integer nanosecond stamp the message carries). Frames as in the README: ``world``, ``body``,
``cam`` (optical), ``marker<id>``; metres.

- the map on ``/tf`` as one ``foxglove.FrameTransform`` world -> marker<id> per marker, and on
  ``/slam/markers`` as a ``foxglove.SceneUpdate``: per marker a plate of its size a millimetre thick and
  its id, in the marker's own frame (so it follows the frame when the map moves it);
- the camera's ``foxglove.CameraCalibration`` (frame ``cam``, as the video's), for the Image panel;
- the trajectory so far, decimated, as ``foxglove.PosesInFrame``;
- a Python log record as ``foxglove.Log``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from tellonav.camera import CameraModel
from tellonav.geometry import Transform
from tellonav.log.writer import frame_transform, pose_message, stamp_to_timestamp

PLATE_THICKNESS_M = 0.001
TEXT_HEIGHT_M = 0.04
_PLATE_COLOR = Color(r=0.95, g=0.95, b=0.95, a=0.9)  # the printed paper, seen on the dark background
_TEXT_COLOR = Color(r=1.0, g=0.6, b=0.1, a=1.0)


def marker_frame(marker_id: int) -> str:
    """The frame id of a marker: ``marker<id>``."""
    return f"marker{int(marker_id)}"


@dataclass(frozen=True)
class MarkerPose:
    """One mapped marker: ``world_T_marker`` and its side (m)."""

    marker_id: int
    size_m: float
    world_T_marker: Transform


def marker_transforms(stamp_ns: int, markers: tuple[MarkerPose, ...]) -> list[FrameTransform]:
    """world -> marker<id> for every marker, in map order."""
    return [frame_transform(stamp_ns, "world", marker_frame(m.marker_id), m.world_T_marker) for m in markers]


def marker_scene(stamp_ns: int, markers: tuple[MarkerPose, ...]) -> SceneUpdate:
    """Per marker one entity ``marker<id>`` in its own frame: a plate (its size, 1 mm thick, its face at
    the marker's z = 0) and its id a little in front of it.

    The update first deletes every entity, so a marker the map lost (an estimator restarted empty)
    disappears; Foxglove applies an update's deletions before its entities, and the stable ids make each
    update replace the last."""
    stamp = stamp_to_timestamp(stamp_ns)
    plate_pose = Pose(position=Vector3(z=-PLATE_THICKNESS_M / 2), orientation=Quaternion(w=1.0))
    entities = []
    for m in markers:
        size = float(m.size_m)
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=marker_frame(m.marker_id),
                id=marker_frame(m.marker_id),
                frame_locked=True,  # follows the frame when a later /tf moves the marker
                cubes=[
                    CubePrimitive(
                        pose=plate_pose, size=Vector3(x=size, y=size, z=PLATE_THICKNESS_M), color=_PLATE_COLOR
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=Pose(position=Vector3(z=0.02), orientation=Quaternion(w=1.0)),
                        billboard=True,
                        font_size=TEXT_HEIGHT_M,
                        scale_invariant=False,
                        color=_TEXT_COLOR,
                        text=str(int(m.marker_id)),
                    )
                ],
            )
        )
    return SceneUpdate(
        deletions=[SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletion.ALL)], entities=entities
    )


def camera_calibration(stamp_ns: int, camera: CameraModel, frame_id: str = "cam") -> CameraCalibration:
    """The camera's intrinsics as ``foxglove.CameraCalibration`` (ROS's CameraInfo layout: K, P row-major,
    R identity, D in OpenCV's order; ``plumb_bob`` for up to five coefficients, ``rational_polynomial``
    for eight). ``camera`` must know its image size."""
    d = [float(v) for v in camera.dist]
    model = "plumb_bob" if len(d) <= 5 else "rational_polynomial"
    d += [0.0] * ((5 if len(d) <= 5 else 8) - len(d))
    fx, fy, cx, cy = float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)
    return CameraCalibration(
        timestamp=stamp_to_timestamp(stamp_ns),
        frame_id=frame_id,
        width=int(camera.width),
        height=int(camera.height),
        distortion_model=model,
        D=d,
        K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


@dataclass(frozen=True)
class TrajectoryConfig:
    """Decimation of the trajectory message.

    A pose is kept when it is ``min_step_m`` or ``min_turn_rad`` from the last kept one; the message
    goes out at most every ``period_ns`` (of pose stamps) and only when a pose was kept. Over
    ``max_points`` every second pose is dropped (the spacing doubles), so a message stays under
    ~30 kB however long the flight: at most 30 kB/s, against the video's 100-300 kB/s."""

    min_step_m: float = 0.05
    min_turn_rad: float = math.radians(5.0)
    period_ns: int = 1_000_000_000
    max_points: int = 500


@dataclass
class TrajectoryDecimator:
    """The trajectory so far (``world_T_<frame>`` poses), decimated; see :class:`TrajectoryConfig`."""

    frame_id: str = "world"
    config: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    _poses: list[Transform] = field(default_factory=list)
    _last_sent_ns: int | None = None
    _changed: bool = False

    @property
    def poses(self) -> tuple[Transform, ...]:
        return tuple(self._poses)

    def add(self, stamp_ns: int, world_T_x: Transform) -> PosesInFrame | None:
        """Take one pose; the message of the whole trajectory when one is due, else None."""
        c = self.config
        if not self._poses or _far(self._poses[-1], world_T_x, c.min_step_m, c.min_turn_rad):
            self._poses.append(world_T_x)
            self._changed = True
            if len(self._poses) > c.max_points:
                # keep the newest pose: the drone's current position must stay on the line
                self._poses = self._poses[-1::-2][::-1]
        due = self._last_sent_ns is None or stamp_ns - self._last_sent_ns >= c.period_ns
        if not (self._changed and due):
            return None
        self._changed = False
        self._last_sent_ns = stamp_ns
        return PosesInFrame(
            timestamp=stamp_to_timestamp(stamp_ns),
            frame_id=self.frame_id,
            poses=[pose_message(p) for p in self._poses],
        )


def _far(a: Transform, b: Transform, step_m: float, turn_rad: float) -> bool:
    return a.distance_to(b) >= step_m or a.angle_to(b) >= turn_rad


def log_level(levelno: int) -> int:
    """Python's logging level as ``foxglove.Log.Level`` (in between levels round down; NOTSET unknown)."""
    if levelno >= logging.CRITICAL:
        return int(Log.FATAL)
    if levelno >= logging.ERROR:
        return int(Log.ERROR)
    if levelno >= logging.WARNING:
        return int(Log.WARNING)
    if levelno >= logging.INFO:
        return int(Log.INFO)
    if levelno > logging.NOTSET:
        return int(Log.DEBUG)
    return int(Log.UNKNOWN)


def log_message(stamp_ns: int, levelno: int, message: str, name: str, file: str, line: int) -> Log:
    """One log line as ``foxglove.Log``: ``name`` the logger's, ``file`` and ``line`` where it was logged."""
    return Log(
        timestamp=stamp_to_timestamp(stamp_ns),
        level=log_level(levelno),  # type: ignore[arg-type]
        message=message,
        name=name,
        file=file,
        line=max(0, int(line)),
    )
