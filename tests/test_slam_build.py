"""The map build core: rendered image folders and synthetic CSVs through detection + estimation, the
summary's counts, TUM formatting, the progress bar and the errors (no marker, wrong image size)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from test_slam_inputs import CAMERA, DICT, LAYOUT, MARKER_SIZE_M, expected_corners, render, view, write_frames

from slam.build import BuildConfig, build_map, format_stamp_s, tum_text
from slam.cli import _unsized_terminal, progress_bar
from slam.detect import DetectorConfig
from slam.inputs import open_input
from slam.types import PoseEstimate
from tellonav.camera import CameraModel
from tellonav.errors import ConfigError, EstimatorError, InputError
from tellonav.geometry import Transform

N_VIEWS = 14  # the chain baseline needs 12 views of a marker pair before it links them
CONFIG = BuildConfig(dictionary=DICT, marker_size_m=MARKER_SIZE_M, origin_id=1)


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("views")
    write_frames(d, N_VIEWS)
    return d


@pytest.mark.parametrize("method", ["batch", "isam2"])
def test_rendered_folder_builds_the_true_map_and_trajectory(frames_dir: Path, method: str) -> None:
    cfg = BuildConfig(dictionary=DICT, marker_size_m=MARKER_SIZE_M, origin_id=1, method=method, fps=10.0)
    done: list[int] = []
    result = build_map(open_input(frames_dir, fps=cfg.fps), CAMERA, cfg, progress=done.append)
    assert done == list(range(1, N_VIEWS + 1))
    m = result.map
    assert m.ids == (1, 2, 3, 4) and m.anchored_at_origin and m.dictionary == DICT
    for mid, (x, y) in LAYOUT.items():
        est = m.marker(mid).world_T_marker
        # ArUco's corner bias (ECOSYSTEM-NOTES) shrinks 66 px markers by ~1 %: about 6 mm at 0.9 m
        assert np.linalg.norm(est.t - [x, y, 0.0]) < 0.01, (mid, est)
        assert est.angle_to(Transform.identity()) < math.radians(2.5)
        assert m.marker(mid).size_m == MARKER_SIZE_M
    assert len(result.trajectory) == N_VIEWS
    for k, pose in enumerate(result.trajectory):
        assert pose.stamp_ns == k * 100_000_000
        # a narrow view of a small patch couples tilt and sideways shift (1 deg ~ 1.6 cm at 0.9 m); online,
        # the first frame has only the anchor to go by (the others enter with it, free), hence 3 cm ~ 2 deg
        assert pose.world_T_cam.distance_to(view(k)) < (0.02 if method == "batch" else 0.03)
        assert pose.world_T_cam.angle_to(view(k)) < math.radians(1.5 if method == "batch" else 2.0)
    s = result.summary
    assert s.method == method and s.frames_total == N_VIEWS and s.frames_used == N_VIEWS
    assert s.frames_no_marker == 0 and s.rejected_near_border == {}
    assert s.detections[1] == s.detections[2] == N_VIEWS  # 3 and 4 leave the view in the last frames
    assert min(s.detections[3], s.detections[4]) >= N_VIEWS // 2
    # isam2: against the trajectory as it stood after each frame; its early frames had only the anchor.
    # (The texture's markers come from generateImageMarker at 100 px for 6 cells: borders 17 px, 2 % of a
    # cell wide, which the border-width correction reads as 0.01 cells of bias: 0.96 -> 1.05 px here.)
    assert 0.0 < s.reprojection_rms_px < (0.5 if method == "batch" else 1.1)
    assert set(s.marker_position_sigma_m) == {1, 2, 3, 4}
    # a frame counts as an observation once the estimator used the marker in it (new ones wait for a clear view)
    assert result.observations[1] == N_VIEWS
    assert all(N_VIEWS // 2 <= result.observations[i] <= s.detections[i] for i in (2, 3, 4))
    assert result.neighbours[1] == frozenset({2, 3, 4})


def test_chain_method_runs(frames_dir: Path) -> None:
    cfg = BuildConfig(dictionary=DICT, marker_size_m=MARKER_SIZE_M, method="chain")
    result = build_map(open_input(frames_dir), CAMERA, cfg)
    assert {1, 2} <= set(result.map.ids)  # it links a pair only after 12 joint views
    # the chain's origin is the first marker it sees; relative geometry still holds
    a, b = result.map.marker(1).world_T_marker, result.map.marker(2).world_T_marker
    assert abs(a.distance_to(b) - 0.25) < 0.01


def test_summary_counts_border_rejections_and_frames_without_markers(tmp_path: Path) -> None:
    # synthetic CSV: exact corners of the rendered scene; marker 4 pushed against the image border in frame 2
    rows = ["stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3"]
    for k in range(6):
        _, H = render(view(k))
        for mid in (1, 2, 3, 4):
            c = expected_corners(H, mid)
            if k == 2 and mid == 4:
                c = c - c.min(axis=0) + 2.0  # within 2 % of the top-left corner
            rows.append(f"{k / 10:.1f},{mid}," + ",".join(f"{v:.5f}" for v in c.reshape(-1)))
    p = tmp_path / "det.csv"
    p.write_text("\n".join(rows) + "\n")
    det_cfg = DetectorConfig(dictionary=DICT, marker_size_m=MARKER_SIZE_M)
    result = build_map(open_input(p, camera=CAMERA, detector_config=det_cfg), CAMERA, CONFIG)
    s = result.summary
    assert s.frames_total == 6 and s.frames_used == 6
    assert s.rejected_near_border == {4: 1}
    assert s.detections == {1: 6, 2: 6, 3: 6, 4: 5}
    assert s.reprojection_rms_px < 0.05  # exact corners: only the solver's tolerance is left
    text = "\n".join(s.lines())
    assert "rejected by the border rule (id: detections): 4: 1" in text
    assert "frames: 6 total, 6 used, 0 with no marker" in text
    assert "marker 4: 5 detections, position sigma" in text


def test_per_id_marker_sizes_are_used(tmp_path: Path) -> None:
    rows = ["stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3"]
    for k in range(4):
        _, H = render(view(k))
        for mid in (1, 2):
            rows.append(f"{k},{mid}," + ",".join(f"{v:.5f}" for v in expected_corners(H, mid).reshape(-1)))
    p = tmp_path / "det.csv"
    p.write_text("\n".join(rows) + "\n")
    # marker 2 declared twice as large: it must come out twice as far from the camera, with that size
    cfg = BuildConfig(dictionary=DICT, marker_size_m=MARKER_SIZE_M, marker_sizes_m={2: 2 * MARKER_SIZE_M})
    result = build_map(open_input(p, camera=CAMERA, detector_config=cfg.detector_config()), CAMERA, cfg)
    assert result.map.marker(2).size_m == 2 * MARKER_SIZE_M
    assert result.map.marker(1).size_m == MARKER_SIZE_M
    assert result.summary.detections_unused.get(2, 0) + result.summary.detections.get(2, 0) >= 4


def test_no_marker_at_all_is_an_error(tmp_path: Path) -> None:
    import cv2

    d = tmp_path / "blank"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"{i}.png"), np.full((480, 640, 3), 180, np.uint8))
    with pytest.raises(EstimatorError, match=r"no DICT_4X4_50 marker found in 3 frames"):
        build_map(open_input(d), CAMERA, CONFIG)


def test_wrong_dictionary_finds_nothing(frames_dir: Path) -> None:
    cfg = BuildConfig(dictionary="DICT_7X7_100", marker_size_m=MARKER_SIZE_M)
    with pytest.raises(EstimatorError, match=f"no DICT_7X7_100 marker found in {N_VIEWS} frames"):
        build_map(open_input(frames_dir), CAMERA, cfg)


def test_image_size_must_match_the_calibration(frames_dir: Path) -> None:
    wrong = CAMERA.with_size(960, 720)
    with pytest.raises(InputError, match=r"images are 640x480 but the camera 'pinhole640' is calibrated for 960x720"):
        build_map(open_input(frames_dir), wrong, CONFIG)
    # a camera file without a size takes the images'
    result = build_map(open_input(frames_dir), CAMERA.with_size(0, 0), CONFIG)
    assert len(result.trajectory) == N_VIEWS


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"marker_size_m": 0.0}, "marker size must be > 0 m"),
        ({"marker_size_m": -0.1}, "marker size must be > 0 m"),
        ({"marker_sizes_m": {3: 0.0}}, "marker size of id 3 must be > 0 m"),
        ({"dictionary": "DICT_8X8_5"}, "unknown dictionary 'DICT_8X8_5'"),
        ({"method": "ekf"}, "method must be one of isam2, batch, chain"),
        ({"origin_mount": "ceiling"}, "origin mount must be one of floor, wall"),
        ({"fps": 0.0}, "fps must be > 0"),
    ],
)
def test_config_validation(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        BuildConfig(**kwargs)


def test_tum_lines_are_world_T_cam_with_exact_stamps() -> None:
    T = Transform.from_rpy(0.1, -0.2, 0.3, [1.0, -2.0, 0.5])
    body = Transform.identity()
    poses = [
        PoseEstimate(1560889276319019794, body, T, np.eye(6), np.eye(6), (1,)),
        PoseEstimate(5, body, Transform.identity(), np.eye(6), np.eye(6), (1,)),
    ]
    lines = tum_text(poses).splitlines()
    assert lines[0] == "0.000000005 0.000000000 0.000000000 0.000000000 0.000000000 0.000000000 0.000000000 1.000000000"
    f = lines[1].split()
    assert f[0] == "1560889276.319019794"
    assert [float(v) for v in f[1:4]] == [1.0, -2.0, 0.5]
    assert np.allclose([float(v) for v in f[4:]], T.quat_xyzw(), atol=1e-9)
    assert format_stamp_s(-1_500_000_000) == "-1.500000000"
    assert tum_text([]) == ""


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_draws_on_a_terminal_only() -> None:
    term = _Terminal()
    with progress_bar(4, term, quiet=False) as progress:
        assert progress is not None
        for i in range(1, 5):
            progress(i)
    text = term.getvalue()
    assert "\r" in text and "map build" in text and "4/4" in text and "100%" in text
    # a pipe or a log file (not a terminal) gets nothing, nor does --quiet on a terminal
    for stream, quiet in ((io.StringIO(), False), (_Terminal(), True)):
        with progress_bar(1000, stream, quiet=quiet) as progress:
            assert progress is None
        assert stream.getvalue() == ""


def test_progress_bar_on_a_terminal_that_reports_no_size() -> None:
    import fcntl
    import os
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    try:
        with os.fdopen(os.dup(slave), "w") as term:
            assert _unsized_terminal(term) == {"ncols": 80, "nrows": 24}  # a bare pty: 0 x 0
            fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
            assert _unsized_terminal(term) == {}  # a sized one: tqdm measures it itself
        assert _unsized_terminal(io.StringIO()) == {}
    finally:
        os.close(master)
        os.close(slave)


def test_flight_log_build_uses_video_and_state(tmp_path: Path) -> None:
    from test_slam_inputs import encode_h264

    from tellonav.camera import body_T_cam_from_tilt
    from tellonav.log.reader import is_keyframe
    from tellonav.log.writer import FlightLogWriter
    from tellonav.messages import AccessUnit, TelloState

    # a camera pointing straight down from a (nearly) level body, so the state's attitude is plausible
    down = CameraModel(CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, CAMERA.dist, 640, 480, "down",
                       body_T_cam_from_tilt(90.0, (0.0, 0.0, 0.0)))
    n = 12
    units = encode_h264([render(view(k))[0] for k in range(n)])
    path = tmp_path / "flight.mcap"
    t0 = 2_000_000_000
    with FlightLogWriter.open(path) as log:
        for k, data in enumerate(units):
            stamp = t0 + k * 50_000_000
            roll, pitch, yaw = (view(k) * down.body_T_cam.inverse()).rpy()
            log.on_state(stamp - 1_000_000, b"", TelloState(stamp - 1_000_000, "2.0", roll, pitch, yaw, (0.0, 0.0, 0.0),
                                                            (0.0, 0.0, 9.81), 0.9, 0.9, 0.0, 1.0, 1.0, 40.0, 41.0))
            log.on_access_unit(AccessUnit(stamp, data, is_keyframe(data)))
    result = build_map(open_input(path), down, CONFIG)
    s = result.summary
    assert s.state_packets == n and s.frames_total == n and s.frames_used == n
    assert [p.stamp_ns for p in result.trajectory] == [t0 + k * 50_000_000 for k in range(n)]
    for mid, (x, y) in LAYOUT.items():
        assert np.linalg.norm(result.map.marker(mid).world_T_marker.t - [x, y, 0.0]) < 0.01
    for k, pose in enumerate(result.trajectory):
        assert pose.world_T_cam.distance_to(view(k)) < 0.02
        # body = camera turned back up: level within the views' tilts
        assert pose.world_T_body.distance_to(pose.world_T_cam) < 1e-9


def test_the_state_settings_reach_the_estimator() -> None:
    """map build's state options are the estimator's, by the same names (``--tof``, ``--no-heading``)."""
    assert BuildConfig().estimator_config().use_tof is False
    assert BuildConfig().estimator_config().use_heading is True
    cfg = BuildConfig(use_tof=True, use_heading=False).estimator_config()
    assert cfg.use_tof is True and cfg.use_heading is False
