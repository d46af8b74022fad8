"""The Foxglove scene messages (tellonav/log/scene.py) and the writer's mirror: what a 3-D panel reads."""

from __future__ import annotations

import io
import logging
import math

import numpy as np
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion

from tellonav.camera import CameraModel
from tellonav.geometry import Transform
from tellonav.log.scene import (
    PLATE_THICKNESS_M,
    MarkerPose,
    TrajectoryConfig,
    TrajectoryDecimator,
    camera_calibration,
    log_level,
    log_message,
    marker_scene,
    marker_transforms,
)
from tellonav.log.writer import ChannelSchema, FlightLogWriter

MARKERS = (
    MarkerPose(1, 0.0957, Transform.identity()),
    MarkerPose(7, 0.2, Transform.from_rpy(0.0, 0.0, math.pi / 2, [0.6, -0.1, 0.0])),
)


def test_marker_transforms_are_world_to_each_marker_with_its_pose():
    tfs = marker_transforms(5_000_000_123, MARKERS)
    assert [(t.parent_frame_id, t.child_frame_id) for t in tfs] == [("world", "marker1"), ("world", "marker7")]
    t7 = tfs[1]
    assert (t7.translation.x, t7.translation.y, t7.translation.z) == (0.6, -0.1, 0.0)
    q = MARKERS[1].world_T_marker.quat_xyzw()
    assert np.allclose([t7.rotation.x, t7.rotation.y, t7.rotation.z, t7.rotation.w], q)
    assert (t7.timestamp.seconds, t7.timestamp.nanos) == (5, 123)


def test_marker_scene_has_a_thin_plate_of_the_markers_size_and_its_id_in_its_frame():
    update = marker_scene(1, MARKERS)
    # everything deleted first, so a marker the map lost does not linger
    assert [d.type for d in update.deletions] == [SceneEntityDeletion.ALL]
    by_id = {e.id: e for e in update.entities}
    assert set(by_id) == {"marker1", "marker7"}
    e7 = by_id["marker7"]
    assert e7.frame_id == "marker7" and e7.frame_locked
    (plate,) = e7.cubes
    assert (plate.size.x, plate.size.y, plate.size.z) == (0.2, 0.2, PLATE_THICKNESS_M)
    assert plate.pose.position.z == -PLATE_THICKNESS_M / 2  # its face on the marker's plane
    assert [t.text for t in e7.texts] == ["7"]
    # the same map gives the same ids: an update replaces the last
    assert [e.id for e in marker_scene(2, MARKERS).entities] == [e.id for e in update.entities]


def test_camera_calibration_is_the_cameras_matrix_in_ros_layout():
    cam = CameraModel(921.0, 919.0, 480.5, 360.2, dist=(-0.01, 0.2, 0.001, -0.002), width=960, height=720)
    c = camera_calibration(3, cam)
    assert c.frame_id == "cam" and (c.width, c.height) == (960, 720)
    assert c.distortion_model == "plumb_bob" and list(c.D) == [-0.01, 0.2, 0.001, -0.002, 0.0]
    assert np.allclose(np.reshape(c.K, (3, 3)), cam.K)
    assert np.allclose(np.reshape(c.P, (3, 4))[:, :3], cam.K) and list(c.R) == [1, 0, 0, 0, 1, 0, 0, 0, 1]
    eight = CameraModel(1, 1, 0, 0, dist=tuple(range(8)), width=2, height=2)
    assert camera_calibration(0, eight).distortion_model == "rational_polynomial"


def test_trajectory_is_decimated_rate_limited_and_bounded():
    config = TrajectoryConfig(min_step_m=0.05, period_ns=1_000_000_000, max_points=40)
    traj = TrajectoryDecimator(config=config)
    sent = []
    for i in range(3000):  # 30 fps for 100 s, 1 cm per frame: 30 m
        msg = traj.add(i * 33_333_333, Transform.from_rpy(0, 0, 0, [0.01 * i, 0.0, 0.3]))
        if msg is not None:
            sent.append(msg)
            # the newest pose stays the end of the line, also after halving
            assert math.isclose(msg.poses[-1].position.x, 0.01 * i, abs_tol=0.05)
    assert 90 <= len(sent) <= 101  # at most once a second of stamps
    assert all(len(m.poses) <= 40 for m in sent) and len(sent[-1].poses) > 20
    assert sent[-1].frame_id == "world"
    xs = [p.position.x for p in sent[-1].poses]
    assert xs == sorted(xs) and xs[0] == 0.0
    # hovering adds nothing, so nothing is sent
    still = TrajectoryDecimator()
    assert still.add(0, Transform.identity()) is not None
    assert all(still.add(k * 2_000_000_000, Transform.identity()) is None for k in range(1, 5))
    # a turn on the spot is kept
    assert still.add(20_000_000_000, Transform.from_rpy(0, 0, math.radians(10), [0, 0, 0])) is not None


def test_log_levels_and_fields():
    assert [log_level(v) for v in (0, 5, 10, 20, 25, 30, 40, 50, 60)] == [
        Log.UNKNOWN, Log.DEBUG, Log.DEBUG, Log.INFO, Log.INFO, Log.WARNING, Log.ERROR, Log.FATAL, Log.FATAL
    ]  # fmt: skip
    m = log_message(7, logging.WARNING, "hello", "tellonav.slam", "slam/service.py", 42)
    assert (m.level, m.message, m.name, m.file, m.line) == (
        Log.WARNING,
        "hello",
        "tellonav.slam",
        "slam/service.py",
        42,
    )


class _Recorder:
    def __init__(self) -> None:
        self.got: list[tuple[str, int, ChannelSchema, bytes]] = []

    def on_message(self, topic: str, stamp_ns: int, schema: ChannelSchema, data: bytes) -> None:
        self.got.append((topic, stamp_ns, schema, data))


def test_the_mirror_gets_the_bytes_the_log_holds():
    from tellonav.log.reader import FlightLogReader

    stream = io.BytesIO()
    mirror = _Recorder()
    with FlightLogWriter(stream) as w:
        w.set_mirror(mirror)
        w.write_pose("/slam/world_T_body", 10, "world", Transform.from_rpy(0, 0, 0.3, [1, 2, 3]))
        w.write_json("/x", 11, {"a": 1}, "tellonav.x", {"type": "object"})
    topics = [m[0] for m in mirror.got]
    assert topics == ["/slam/world_T_body", "/x"]
    _, stamp, schema, data = mirror.got[0]
    assert stamp == 10 and schema.name == "foxglove.PoseInFrame" and schema.message_encoding == "protobuf"
    assert PoseInFrame.FromString(data).pose.position.y == 2.0
    stream.seek(0)
    from mcap.reader import make_reader

    logged = {c.topic: m.data for _, c, m in make_reader(stream).iter_messages()}
    assert logged["/slam/world_T_body"] == data and logged["/x"] == mirror.got[1][3] == b'{"a":1}'
    stream.seek(0)
    assert FlightLogReader(stream).summary().count("/x") == 1
