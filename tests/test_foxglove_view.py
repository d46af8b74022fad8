"""A flight as Foxglove sees it: the SLAM log's scene (markers on /tf and as plates, calibration,
trajectory, log lines), and the same channels live over Foxglove's WebSocket protocol."""

from __future__ import annotations

import json
import logging
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, free_tcp_port
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader
from rendered import FAST, FIRST_STAMP_NS, render_walls_log

from slam.detect import DetectorConfig
from slam.estimator import EstimatorConfig
from slam.pipeline import SlamPipeline
from slam.service import SlamService
from slam.sources import replay_source
from tellonav.camera import load_camera
from tellonav.log import topics
from tellonav.log.handler import logging_to
from tellonav.log.writer import FlightLogWriter


def _messages(path: Path) -> list[tuple[str, str, bytes]]:
    """(topic, schema name, data) of every message, in log order."""
    with path.open("rb") as f:
        return [(c.topic, s.name if s else "", m.data) for s, c, m in make_reader(f).iter_messages()]


def test_the_slam_log_is_a_scene(tmp_path, caplog):
    caplog.set_level(logging.INFO)  # what `tellonav` sets; pytest's root logger says WARNING
    video = tmp_path / "walls.mcap"
    render_walls_log(video, frames=36, options=FAST)  # 1.2 s
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    pipeline = SlamPipeline(camera, DetectorConfig(), EstimatorConfig(origin_mount="wall"))
    out = tmp_path / "slam.mcap"
    with FlightLogWriter.open(out) as flight_log, logging_to(flight_log):
        service = SlamService(pipeline, None, flight_log, latency_from_stamp=False)
        service.run(replay_source(video, False, threading.Event()))
    final = service.last_map
    assert final is not None and {1, 2, 3} <= set(final.ids)
    msgs = _messages(out)
    schemas = {(t, s) for t, s, _ in msgs}
    count = Counter(t for t, _, _ in msgs)

    # every map change: one world -> marker<id> per marker on /tf, and one scene of them
    maps = [json.loads(d) for t, _, d in msgs if t == "/slam/map"]
    tfs = [FrameTransform.FromString(d) for t, s, d in msgs if t == topics.TF]
    assert (topics.TF, "foxglove.FrameTransform") in schemas
    to_markers = [tf for tf in tfs if tf.child_frame_id.startswith("marker")]
    assert all(tf.parent_frame_id == "world" for tf in to_markers)
    assert len(to_markers) == sum(len(m["markers"]) for m in maps)  # not on frames that left the map alone
    assert {tf.child_frame_id for tf in to_markers} == {f"marker{i}" for i in final.ids}
    last_stamp = max(tf.timestamp.ToNanoseconds() for tf in to_markers)
    assert len([tf for tf in to_markers if tf.timestamp.ToNanoseconds() == last_stamp]) == len(final.markers)
    m2 = next(tf for tf in reversed(to_markers) if tf.child_frame_id == "marker2")
    assert abs(m2.translation.x - final.marker(2).world_T_marker.t[0]) < 1e-9

    assert (topics.SLAM_MARKERS, "foxglove.SceneUpdate") in schemas and count[topics.SLAM_MARKERS] == len(maps)
    scene = SceneUpdate.FromString(next(d for t, _, d in reversed(msgs) if t == topics.SLAM_MARKERS))
    assert sorted(e.id for e in scene.entities) == sorted(f"marker{i}" for i in final.ids)
    assert all(e.frame_id == e.id and e.cubes[0].size.x == final.marker(int(e.id[6:])).size_m for e in scene.entities)

    # the drone and its camera in the tree: world -> body per pose, body -> cam with the calibration
    assert sum(tf.child_frame_id == "body" for tf in tfs) == count["/slam/world_T_body"] > 10
    assert sum(tf.child_frame_id == "cam" and tf.parent_frame_id == "body" for tf in tfs) == 2
    # the calibration beside the video, once a second from the first frame: at 0 s and 1 s of 1.2 s
    assert (topics.CAMERA_CALIBRATION, "foxglove.CameraCalibration") in schemas
    assert count[topics.CAMERA_CALIBRATION] == 2
    assert (topics.SLAM_TRAJECTORY, "foxglove.PosesInFrame") in schemas and 1 <= count[topics.SLAM_TRAJECTORY] <= 2

    # the service's own log line, with where it was logged
    assert (topics.LOG, "foxglove.Log") in schemas
    lines = [Log.FromString(d) for t, _, d in msgs if t == topics.LOG]
    ok = [g for g in lines if g.message == "replay: localisation ok"]
    assert ok and ok[0].level == Log.INFO and ok[0].name == "tellonav.slam" and ok[0].file.endswith("service.py")
    assert ok[0].line > 0


def _recv_json(ws, op: str, timeout_s: float) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        if isinstance(m, str) and json.loads(m)["op"] == op:
            return json.loads(m)
    raise AssertionError(f"no {op!r} within {timeout_s} s")


@pytest.mark.process
@pytest.mark.slow
def test_live_view_serves_the_pose_over_foxglove_websocket(tmp_path):
    ws_client = pytest.importorskip("websockets.sync.client")
    video = tmp_path / "walls.mcap"
    render_walls_log(video, frames=40, frame_ns=500_000_000, options=FAST)  # 20 s in real time: time to join under load
    port = free_tcp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tellonav.cli", "slam", "--replay", str(video), "--realtime",
         "--origin-mount", "wall", "--name", "fox", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}",
         "--no-log", "--foxglove", "--foxglove-port", str(port)],
        cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"}, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60  # imports gtsam and OpenCV first
        line = ""
        while "Foxglove live view" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
            assert line or proc.poll() is None, "the service exited before serving"
        assert f"ws://127.0.0.1:{port}" in line
        with ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            assert _recv_json(ws, "serverInfo", 5)["name"] == "tellonav slam"
            channel = None
            while channel is None:  # channels are advertised as their first message goes out
                ads = _recv_json(ws, "advertise", 20)["channels"]
                channel = next((c for c in ads if c["topic"] == "/slam/world_T_body"), None)
            assert channel["encoding"] == "protobuf" and channel["schemaName"] == "foxglove.PoseInFrame"
            fds = descriptor_pb2.FileDescriptorSet.FromString(__import__("base64").b64decode(channel["schema"]))
            assert any(m.name == "PoseInFrame" for f in fds.file for m in f.message_type)
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}))
            deadline = time.monotonic() + 20
            while True:
                m = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
                if isinstance(m, bytes) and m[0] == 1:  # message data: op, subscription, log time, payload
                    break
            subscription, log_time = struct.unpack_from("<IQ", m, 1)
            pose = PoseInFrame.FromString(m[13:])
        assert subscription == 7 and pose.frame_id == "world"
        assert log_time == pose.timestamp.ToNanoseconds() and (log_time - FIRST_STAMP_NS) % 250_000_000 == 0
        # the drone is in front of the wall markers, about 2 m back from them along -y (walls.yaml)
        assert -2.4 < pose.pose.position.y < -1.6
        proc.send_signal(signal.SIGINT)  # Ctrl-C: the service stops serving and ends cleanly
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_controller_logs_its_target_marker_and_its_error(tmp_path):
    from control.controller import ControlStatus, Phase
    from control.law import Sticks
    from control.node import log_target
    from slam.types import MapEstimate, MarkerEstimate
    from tellonav.geometry import Transform

    world_T_marker = Transform.from_rpy(0.0, 0.0, 0.5, [0.6, 0.2, 0.0])
    mapped = MapEstimate(1, "DICT_7X7_100", (MarkerEstimate(39, 0.0957, world_T_marker, np.eye(6)),))

    def status(target_id: int, error: tuple[float, float, float, float] | None) -> ControlStatus:
        return ControlStatus(
            5, Phase.FLYING, True, "track", target_id, error, Sticks(), 0.04, 1.5, 0.6, 0.35, "", None, ()
        )

    out = tmp_path / "control.mcap"
    with FlightLogWriter.open(out) as flight_log:
        log_target(flight_log, 10, status(39, (0.1, -0.02, 0.3, -4.0)), mapped)
        log_target(flight_log, 11, status(39, None), mapped)  # no error (hovering): nothing
        log_target(flight_log, 12, status(40, (0.1, 0.0, 0.0, 0.0)), mapped)  # a target not in the map
        log_target(flight_log, 13, status(39, (0.0, 0.0, 0.0, 1.0)), None)  # no map yet
    msgs = _messages(out)
    assert [(t, s) for t, s, _ in msgs] == [
        (topics.CONTROL_TARGET, "foxglove.PoseInFrame"),
        (topics.CONTROL_ERROR, topics.CONTROL_ERROR_SCHEMA_NAME),
    ]
    target = PoseInFrame.FromString(msgs[0][2])
    assert target.frame_id == "world" and (target.pose.position.x, target.pose.position.y) == (0.6, 0.2)
    error = json.loads(msgs[1][2])
    assert error == {"stamp_ns": 5, "target_id": 39, "x_m": 0.1, "y_m": -0.02, "z_m": 0.3, "yaw_deg": -4.0,
                     "mode": "track"}  # fmt: skip
    with out.open("rb") as f:
        schema = next(s for s, c, _ in make_reader(f).iter_messages() if c.topic == topics.CONTROL_ERROR)
    assert set(json.loads(schema.data)["required"]) == set(error)


def test_fly_gives_the_slam_service_port_and_the_controller_the_next():
    import argparse

    from tellonav.errors import ConfigError
    from tellonav.live import child_foxglove_arguments

    def args(on: bool, port: int) -> argparse.Namespace:
        return argparse.Namespace(foxglove=on, foxglove_port=port)

    assert child_foxglove_arguments(args(False, 8765), 1) == []
    assert child_foxglove_arguments(args(True, 8765), 0) == ["--foxglove", "--foxglove-port", "8765"]
    assert child_foxglove_arguments(args(True, 8765), 1) == ["--foxglove", "--foxglove-port", "8766"]
    assert child_foxglove_arguments(args(True, 0), 1) == ["--foxglove", "--foxglove-port", "0"]  # any free port
    with pytest.raises(ConfigError, match="65535"):
        child_foxglove_arguments(args(True, 65535), 1)


@pytest.mark.process
def test_the_controller_serves_its_view_and_a_busy_port_is_one_error_line(tmp_path):
    ws_client = pytest.importorskip("websockets.sync.client")
    port = free_tcp_port()
    control = [sys.executable, "-m", "tellonav.cli", "control", "--drone", "127.0.0.1", "--name", "fox",
               "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--no-log", "--wait-s", "3",
               "--foxglove", "--foxglove-port", str(port)]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(control, cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        while line and "Foxglove live view" not in line:
            line = proc.stderr.readline()
        assert f"ws://127.0.0.1:{port}" in line
        with ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            assert _recv_json(ws, "serverInfo", 5)["name"] == "tellonav control"
            # a second server on the same port: refused with one line, before anything else starts
            again = subprocess.run(control, cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
        assert again.returncode == 1 and f"--foxglove-port {port}" in again.stderr.splitlines()[-1]
        assert proc.wait(30) == 1  # no SLAM service within 3 s
        assert "no SLAM service" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
