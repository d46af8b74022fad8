import json

import numpy as np
import pytest

from slam import wire
from slam.types import FrameDetections, MapEstimate, MarkerDetection, MarkerEstimate, PoseEstimate
from tellonav.bus import BusConfig, topic
from tellonav.errors import ConfigError, DecodeError
from tellonav.geometry import Transform


def _T(rng):
    q = rng.normal(size=4)
    return Transform.from_quat_xyzw(q / np.linalg.norm(q), rng.normal(size=3))


def _cov(rng):
    a = rng.normal(size=(6, 6))
    return a @ a.T


def test_pose_round_trip():
    rng = np.random.default_rng(7)
    est = PoseEstimate(123, _T(rng), _T(rng), _cov(rng), _cov(rng), (1, 5), True, 0.4)
    msg = wire.decode_pose(wire.encode_pose("tello1", est, 3.5))
    assert msg.drone == "tello1" and msg.latency_ms == 3.5
    out = msg.estimate
    assert out.stamp_ns == 123 and out.markers_seen == (1, 5) and out.keyframe
    assert np.allclose(out.world_T_body.matrix(), est.world_T_body.matrix())
    assert np.allclose(out.world_T_cam.matrix(), est.world_T_cam.matrix())
    assert np.allclose(out.covariance_cam, est.covariance_cam)


def test_map_round_trip():
    rng = np.random.default_rng(8)
    m = MapEstimate(
        1,
        "DICT_7X7_100",
        (MarkerEstimate(1, 0.0957, _T(rng), _cov(rng)), MarkerEstimate(7, 0.2, _T(rng), _cov(rng))),
        4,
        False,
    )
    out = wire.decode_map(wire.encode_map("d", m))
    assert out.ids == (1, 7) and out.version == 4 and not out.anchored_at_origin
    assert np.allclose(out.marker(7).world_T_marker.matrix(), m.marker(7).world_T_marker.matrix())
    assert out.marker(7).size_m == 0.2


def test_detections_and_health():
    corners = np.arange(8, dtype=float).reshape(4, 2)
    f = FrameDetections(5, (960, 720), (MarkerDetection(3, corners, 0.0957, ()),), (9,))
    o = wire.decode_detections(wire.encode_detections("d", f))
    assert o["markers"][0]["corners_px"][3] == [6.0, 7.0] and o["rejected_near_border"] == [9]
    h = wire.Health("d", 9, "ok", "", 10, 8, 4.2, float("nan"), 29.9, None)
    back = wire.decode_health(wire.encode_health(h))
    assert back.frames_localised == 8 and np.isnan(back.latency_ms_p99) and back.state_age_s is None


def test_rejects_wrong_schema_version_and_garbage():
    rng = np.random.default_rng(9)
    est = PoseEstimate(1, _T(rng), _T(rng), np.eye(6), np.eye(6), ())
    obj = json.loads(wire.encode_pose("d", est, 0.0))
    obj["version"] = 2
    with pytest.raises(DecodeError, match="unsupported version 2"):
        wire.decode_pose(json.dumps(obj).encode())
    with pytest.raises(DecodeError, match=r"expected schema 'tellonav\.map'"):
        wire.decode_map(wire.encode_pose("d", est, 0.0))
    with pytest.raises(DecodeError, match="not JSON"):
        wire.decode_pose(b"\xcc\x00")
    del obj["world_T_cam"]
    obj["version"] = 1
    with pytest.raises(DecodeError, match="world_T_cam"):
        wire.decode_pose(json.dumps(obj).encode())


def test_topics_and_endpoints_are_checked():
    assert topic("tello1", "pose") == "tellonav/tello1/pose"
    with pytest.raises(ConfigError):
        topic("a/b", "pose")
    with pytest.raises(ConfigError):
        BusConfig(listen=("127.0.0.1:7447",))
