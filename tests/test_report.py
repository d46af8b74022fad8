"""``tellonav report``: the series it builds (pure), the figures and the MP4 of a simulated flight, and its
errors on unusable inputs.

The flight: thesis course 2 flown in lock-step (control/lockstep.py: simulator, renderer, SLAM and the
controller in one process, seeded) for 18 s of simulated time (take-off, marker 1, the hand-offs to 2 and
3), its logs written as ``tellonav fly`` writes them: ``slam.mcap`` by the SLAM service's own logging
(video, /slam/*), ``control.mcap`` with the controller's status and events as its node logs them, and
``truth.csv``. All on the simulated clock.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import av
import cv2
import numpy as np
import pytest
from conftest import REPO, run_tellonav
from flights import lockstep_pipeline

from tellonav.cli import main
from tellonav.geometry import Transform
from tellonav.log.reader import open_log
from tellonav.tools.report import (
    CONTROL_EVENT_TOPIC,
    CONTROL_STATUS_TOPIC,
    MAP_TOPIC,
    FrameMarks,
    MapMarker,
    Mark,
    collect,
    heading_errors_rad,
    video_rate_hz,
    wrap_rad,
    yaw_rad,
)
from tellonav.tools.report_panel import MARK, TARGET, draw_marks, fit_view
from tellonav.tools.trajectory import Trajectory

COURSE = REPO / "config/courses/thesis2.yaml"
CAMERA = REPO / "config/cameras/tello.yaml"
FLIGHT_S = 18.0
FPS = 15.0
# figure sizes (inches at 110 dpi, report_plots) in pixels
PNG_SIZES = {
    "trajectory.png": (1540, 704),
    "errors.png": (1320, 770),
    "markers.png": (1430, 605),
    "control.png": (1320, 935),
}


def _fly_lockstep(out: Path) -> list:  # type: ignore[type-arg]
    """The flight (see the module's docstring); returns the controller's events."""
    from control import wire as control_wire
    from control.config import load_control_config
    from control.controller import Controller
    from control.lockstep import LockstepOptions, fly_lockstep
    from control.targets import load_target_table
    from slam.service import SlamService
    from tellonav.camera import load_camera
    from tellonav.course import load_course
    from tellonav.log.writer import FlightLogWriter
    from tellonav.messages import AccessUnit
    from tellonav.sim.drone import DroneConfig
    from tellonav.sim.encode import H264Encoder, is_keyframe
    from tellonav.sim.render import Renderer, RenderOptions

    cam = load_camera(CAMERA)
    course = load_course(COURSE)
    table = load_target_table(REPO / "config/targets/thesis.yaml").with_course(course)
    pipeline = lockstep_pipeline(course, cam)
    renderer = Renderer(course, cam, RenderOptions(background_scale=4))
    rng = np.random.default_rng(3)
    encoder = H264Encoder(cam.width, cam.height, FPS, 15)
    truth: list[tuple[int, Transform]] = []
    with FlightLogWriter.open(out / "slam.mcap") as slam_log, FlightLogWriter.open(out / "control.mcap") as ctl_log:
        slam_log.write_metadata(
            "slam", {"camera": str(CAMERA), "dictionary": course.dictionary, "marker_size": "0.0957"}
        )
        service = SlamService(pipeline, None, slam_log, clock_ns=lambda: 0, latency_from_stamp=False)

        class Logged:
            """The pipeline as the live service runs it: each picture logged as video, then stepped."""

            last_map = property(lambda self: pipeline.last_map)

            def step(self, frame):  # type: ignore[no-untyped-def]
                if frame.image is None:
                    return pipeline.step(frame)
                for unit in encoder.encode(frame.image):
                    slam_log.on_access_unit(AccessUnit(frame.stamp_ns, unit, is_keyframe(unit)))
                return service.on_frame(frame)

        class LoggedController:
            """The controller, its status and events logged as control/node.py logs them."""

            def __init__(self, inner: Controller) -> None:
                self.inner = inner

            def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
                return getattr(self.inner, name)

            def step(self, inputs):  # type: ignore[no-untyped-def]
                out = self.inner.step(inputs)
                for e in out.events:
                    data = control_wire.event_dict("t", e)
                    ctl_log.write_json(
                        CONTROL_EVENT_TOPIC, e.stamp_ns, data, "tellonav.control_event", {"type": "object"}
                    )
                status = control_wire.status_dict("t", out.status)
                ctl_log.write_json(
                    CONTROL_STATUS_TOPIC, inputs.stamp_ns, status, "tellonav.control", {"type": "object"}
                )
                return out

        controller = LoggedController(Controller(load_control_config(REPO / "config/control/thesis.yaml"), table, cam))
        result = fly_lockstep(
            course,
            cam,
            Logged(),  # type: ignore[arg-type]
            controller,  # type: ignore[arg-type]
            lambda T: renderer.render(T, rng),
            LockstepOptions(seed=3, fps=FPS, max_flight_s=FLIGHT_S),
            DroneConfig(seed=3),
            on_tick=lambda now, drone, _: truth.append((now, drone.world_T_body)),
        )
    rows = ["stamp_ns,mono_ns,x_m,y_m,z_m,qx,qy,qz,qw"]
    for now, T in truth:
        rows.append(",".join(str(v) for v in (now, now, *T.t, *T.quat_xyzw())))
    (out / "truth.csv").write_text("\n".join(rows) + "\n")
    return result.events


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> SimpleNamespace:
    d = tmp_path_factory.mktemp("fly")
    events = _fly_lockstep(d)
    with open_log(d / "slam.mcap") as log:
        video = [m.log_time_ns for m in log.messages("/tello/video")]
    return SimpleNamespace(dir=d, events=events, video_ns=np.array(video))


@pytest.fixture(scope="module")
def report_dir(flight, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report")
    assert main(["report", str(flight.dir), "--out", str(out)]) == 0
    return out


def _check_png(path: Path, size: tuple[int, int], least: float = 0.01) -> np.ndarray:
    img = cv2.imread(str(path))
    assert img is not None, f"{path} is not a readable PNG"
    assert (img.shape[1], img.shape[0]) == size, path
    drawn = np.any(img < 230, axis=2).mean()
    assert least < drawn < 0.9, f"{path.name}: {drawn:.1%} of the pixels drawn"
    return img


# ----------------------------------------------------------------------------------- the whole report


@pytest.mark.slow
def test_the_report_of_a_fly_directory_writes_every_figure_readable(report_dir) -> None:
    for name, size in PNG_SIZES.items():
        _check_png(report_dir / name, size)
    summary = json.loads((report_dir / "summary.json").read_text())
    assert set(summary["files"]) == {*PNG_SIZES, "flight.mp4", "summary.json", "summary.md"}
    assert all((report_dir / f).is_file() for f in summary["files"])
    assert "ATE against" in (report_dir / "summary.md").read_text()


@pytest.mark.slow
def test_the_summary_holds_the_ate_the_markers_and_the_handoffs(flight, report_dir) -> None:
    summary = json.loads((report_dir / "summary.json").read_text())
    ev = summary["evaluation"]
    assert ev["matched"] > 100 and ev["ate"]["rmse_m"] < 0.03  # the lock-step SLAM is within a few cm
    assert summary["heading_error_deg"]["rmse"] < 2.0
    handoffs = [(e.marker_id, round(e.stamp_ns / 1e9, 3)) for e in flight.events if e.kind.value == "handoff"]
    t0 = flight.video_ns[0] / 1e9
    assert [(h["marker_id"], round(h["t_s"] + t0, 3)) for h in summary["handoffs"]] == handoffs
    assert len(handoffs) >= 2  # the flight is long enough to hand over twice
    ids = {m["id"] for m in summary["markers"]}
    assert {1, 2, 3} <= ids
    m2 = next(m for m in summary["markers"] if m["id"] == 2)
    assert 0 < max(m2["sigma_m"]) < 0.05  # from the map's covariance
    assert summary["map_has_covariance"] is True


@pytest.mark.slow
def test_the_mp4_decodes_and_lasts_as_long_as_the_logged_video(flight, report_dir) -> None:
    stamps = flight.video_ns
    frame_s = 1 / video_rate_hz(stamps)
    with av.open(str(report_dir / "flight.mp4")) as c:
        stream = c.streams.video[0]
        frames = list(c.decode(stream))
        duration_s = float(stream.duration * stream.time_base)
    assert abs(len(frames) - len(stamps)) <= 1  # every logged picture, each decoded
    times = [float(f.pts * f.time_base) for f in frames]
    assert abs((times[-1] - times[0]) - (stamps[-1] - stamps[0]) / 1e9) < 2 * frame_s
    assert abs(duration_s - ((stamps[-1] - stamps[0]) / 1e9 + frame_s)) < 2 * frame_s
    image = frames[len(frames) // 2].to_ndarray(format="bgr24")
    assert image.shape == (540, 720 + 540, 3)  # camera scaled to 540 px high, beside the square panel
    assert image[:, :720].std() > 10 and image[:, 720:].std() > 10


@pytest.mark.slow
def test_a_single_log_with_truth_given_as_a_file_and_no_video(flight, tmp_path) -> None:
    out = tmp_path / "r"
    code = main(
        [
            "report",
            str(flight.dir / "slam.mcap"),
            "--truth",
            str(flight.dir / "truth.csv"),
            "--out",
            str(out),
            "--no-video",
        ]
    )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["evaluation"]["truth"]["kind"] == "truth-csv"
    assert summary["video"] is None and not (out / "flight.mp4").exists()
    # no control.mcap beside a single file: no control figure, and the summary says so
    assert not (out / "control.png").exists()
    assert any("/control/status" in n for n in summary["notes"])
    _check_png(out / "errors.png", PNG_SIZES["errors.png"])


@pytest.mark.slow
def test_a_given_truth_that_does_not_overlap_the_log_is_one_clear_error(flight, tmp_path, capsys) -> None:
    lines = (flight.dir / "truth.csv").read_text().splitlines()
    shifted = [lines[0]] + [
        ",".join([str(int(f[0]) + 10**12), str(int(f[1]) + 10**12), *f[2:]])
        for f in (row.split(",") for row in lines[1:])
    ]
    (tmp_path / "late.csv").write_text("\n".join(shifted) + "\n")
    args = ["report", str(flight.dir / "slam.mcap"), "--truth", str(tmp_path / "late.csv"), "--out", str(tmp_path)]
    assert main([*args, "--no-video"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no estimate poses have a truth pose" in err, err


def _recorded_log(log_path: Path) -> None:
    """A log as the simulator's recorder writes it: 20 pictures (markers 1 and 2 in view), the truth, the run
    record naming the course and camera; no SLAM, no controller."""
    from tellonav.camera import load_camera
    from tellonav.course import load_course
    from tellonav.log.writer import FlightLogWriter
    from tellonav.messages import AccessUnit, GroundTruth
    from tellonav.sim.encode import H264Encoder, is_keyframe
    from tellonav.sim.render import Renderer, RenderOptions

    cam = load_camera(CAMERA)
    course = load_course(COURSE)
    renderer = Renderer(course, cam, RenderOptions(background_scale=4))
    encoder = H264Encoder(cam.width, cam.height, fps=30, keyframe_interval=10)
    rng = np.random.default_rng(7)
    with FlightLogWriter.open(log_path) as log:
        log.write_run_info(course=str(COURSE), camera=str(CAMERA), seed=7)
        for i in range(20):
            world_T_body = Transform.from_rpy(0, 0, math.pi / 2, [0.0, -1.1 + 0.005 * i, 0.45])
            stamp = 2_000_000_000 + i * 33_333_333
            log.on_ground_truth(GroundTruth(stamp, world_T_body))
            for unit in encoder.encode(renderer.render(world_T_body * cam.body_T_cam, rng)):
                log.on_access_unit(AccessUnit(stamp, unit, is_keyframe(unit)))


@pytest.mark.slow
def test_motive_options_without_a_motive_truth_are_refused(flight, tmp_path, capsys) -> None:
    log = str(flight.dir / "slam.mcap")
    assert main(["report", log, "--truth-body", "drone", "--out", str(tmp_path)]) == 1
    assert "--truth-body: only with a Motive CSV as --truth" in capsys.readouterr().err
    truth = str(flight.dir / "truth.csv")
    assert main(["report", log, "--truth", truth, "--truth-body", "drone", "--out", str(tmp_path)]) == 1
    assert "is not a Motive CSV export" in capsys.readouterr().err  # tellonav eval's own check


def test_a_recorded_log_without_slam_draws_its_truth_and_runs_the_detector(tmp_path) -> None:
    """A log as the simulator's recorder writes it (video, /sim/ground_truth, the run record naming the
    course): no estimate, no map, no detections; the report draws the truth and the course's markers and
    finds the markers in the pictures itself."""
    log_path = tmp_path / "rec.mcap"
    _recorded_log(log_path)
    out = tmp_path / "r"
    assert main(["report", str(log_path), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["evaluation"] is None and summary["estimate_poses"] is None
    assert summary["video"]["detections_from"] == "detector"
    assert summary["video"]["frames"] == 20
    from tellonav.course import load_course

    assert {m["id"] for m in summary["markers"]} == set(load_course(COURSE).ids)  # the course's, no sigma
    assert all(m["sigma_m"] is None for m in summary["markers"])
    assert any("no map" in n for n in summary["notes"])
    _check_png(out / "trajectory.png", PNG_SIZES["trajectory.png"])
    _check_png(out / "markers.png", PNG_SIZES["markers.png"], least=0.002)  # says in words that there is no map
    with av.open(str(out / "flight.mp4")) as c:
        image = next(iter(c.decode(video=0))).to_ndarray(format="bgr24")[:, :720]
    # markers 1 and 2 are in view from there: outlined in the detection green
    green = np.all(np.abs(image.astype(int) - MARK) < 40, axis=2).sum()
    assert green > 200, green


@pytest.mark.process
def test_tellonav_report_runs_as_a_command(tmp_path) -> None:
    _recorded_log(tmp_path / "rec.mcap")
    done = run_tellonav("report", tmp_path / "rec.mcap", "--out", tmp_path / "r", "--no-video")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1].startswith(f"report: {tmp_path / 'r'} (trajectory.png, markers.png")
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["video"] is None


# ----------------------------------------------------------------------------------- unusable inputs


@pytest.mark.parametrize(
    ("make", "expect"),
    [
        (lambda d: d / "missing.mcap", "missing.mcap: no such file or directory"),
        (lambda d: (d / "notes.mcap").write_text("hello\n") and d / "notes.mcap", "notes.mcap: not a flight log"),
        (lambda d: (d / "empty").mkdir() or d / "empty", "empty: not a `tellonav fly` logs directory: no slam.mcap"),
    ],
    ids=["missing", "not-mcap", "dir-without-slam"],
)
def test_an_unusable_log_is_one_clear_line_naming_it(tmp_path, capsys, make, expect) -> None:
    path = make(tmp_path)
    assert main(["report", str(path), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expect in err, err


def test_out_naming_a_file_and_a_missing_camera_are_refused_before_the_log_is_read(tmp_path, capsys) -> None:
    (tmp_path / "f").write_text("x")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "slam.mcap").write_bytes(b"\x89MCAP0\r\n")  # a log that reading would refuse
    assert main(["report", str(tmp_path / "d"), "--out", str(tmp_path / "f")]) == 1
    assert "--out: " in capsys.readouterr().err
    missing = tmp_path / "nocam.yaml"
    assert main(["report", str(tmp_path / "d"), "--out", str(tmp_path / "o"), "--camera", str(missing)]) == 1
    assert "nocam.yaml" in capsys.readouterr().err


# ----------------------------------------------------------------------------------- the pure parts


def _msg(topic: str, t: int, payload: object) -> SimpleNamespace:
    return SimpleNamespace(topic=topic, log_time_ns=t, payload=payload)


def _map_marker(marker_id: int, world_T_marker: Transform, cov: np.ndarray) -> dict:  # type: ignore[type-arg]
    return {
        "id": marker_id,
        "size_m": 0.1,
        "position_m": list(world_T_marker.t),
        "orientation_xyzw": list(world_T_marker.quat_xyzw()),
        "covariance": list(cov.reshape(36)),
    }


def test_collect_turns_the_map_covariance_into_world_axes_and_reads_the_controller() -> None:
    cov = np.diag([1e-4, 1e-4, 1e-4, 0.01**2, 0.02**2, 0.03**2])  # marker x, y, z: 1, 2, 3 cm
    turned = Transform.from_rpy(0, 0, math.pi / 2, [1.0, 0.0, 0.0])  # marker x along world y
    anchor = _map_marker(1, Transform.identity(), np.diag([1e-14] * 6))
    messages = [
        _msg(MAP_TOPIC, 5, {"anchored_at_origin": False, "markers": [_map_marker(9, turned, cov)]}),  # left out
        _msg(MAP_TOPIC, 10, {"anchored_at_origin": True, "markers": [anchor, _map_marker(2, turned, cov)]}),
        _msg(CONTROL_STATUS_TOPIC, 20, {"error": None, "target_id": 1}),
        _msg(CONTROL_STATUS_TOPIC, 30, {"error": [0.1, None, 0.3, 4.0], "target_id": 2}),
        _msg(CONTROL_EVENT_TOPIC, 25, {"kind": "handoff", "marker_id": 2, "stamp_ns": 25}),
        _msg(CONTROL_EVENT_TOPIC, 26, {"kind": "search", "marker_id": 2, "stamp_ns": 26}),  # not a hand-off
    ]
    r = collect(messages, "test")
    assert [k.marker_id for k in r.markers] == [1, 2]
    np.testing.assert_allclose(r.markers[1].sigma_world_m, [0.02, 0.01, 0.03], atol=1e-12)
    assert r.map_has_covariance and [s.marker_id for s in r.sigma] == [1, 2]
    assert any("marker 1:" in n and "anchor" in n for n in r.notes)
    assert r.control is not None and r.control.target_at(19) is None and r.control.target_at(29) == 1
    np.testing.assert_array_equal(r.control.error[1], [0.1, np.nan, 0.3, 4.0])
    assert [(h.marker_id, h.stamp_ns) for h in r.handoffs] == [(2, 25)]


def test_a_map_without_covariance_says_so() -> None:
    r = collect([_msg(MAP_TOPIC, 1, {"markers": [_map_marker(1, Transform.identity(), np.zeros((6, 6)))]})], "x")
    assert not r.map_has_covariance and r.markers[0].sigma_world_m is None
    assert any("no marker covariance" in n for n in r.notes)


def test_marker_corners_are_in_opencv_order_in_the_world() -> None:
    wall = MapMarker(4, 0.2, Transform.from_rpy(math.pi / 2, 0, 0, [0.0, 1.0, 0.5]))  # facing -y, up is +z
    np.testing.assert_allclose(
        wall.corners_world(), [[-0.1, 1, 0.6], [0.1, 1, 0.6], [0.1, 1, 0.4], [-0.1, 1, 0.4]], atol=1e-12
    )


def test_heading_errors_wrap_and_follow_the_offset() -> None:
    stamps = np.arange(0, 10) * 100_000_000
    yaw_truth = np.linspace(3.0, 3.3, 10)  # across +-pi
    q = np.stack([np.zeros(10), np.zeros(10), np.sin(yaw_truth / 2), np.cos(yaw_truth / 2)], axis=1)
    truth = Trajectory(stamps, np.zeros((10, 3)), q, "truth")
    yaw_est = yaw_truth + 0.05
    est = Trajectory(
        stamps, np.zeros((10, 3)), np.stack([q[:, 0], q[:, 1], np.sin(yaw_est / 2), np.cos(yaw_est / 2)], 1), "e"
    )
    ev = SimpleNamespace(stamps_s=stamps[2:8] / 1e9, truth_T_estimate=Transform.identity(), offset_s=0.0)
    np.testing.assert_allclose(heading_errors_rad(ev, est, truth), 0.05, atol=1e-9)  # type: ignore[arg-type]
    np.testing.assert_allclose(wrap_rad(np.array([3 * math.pi, -0.5])), [-math.pi, -0.5])
    assert yaw_rad(q)[0] == pytest.approx(3.0)


def test_the_video_rate_is_the_median_interval() -> None:
    stamps = np.cumsum([0] + [33_333_333] * 20 + [200_000_000] + [33_333_333] * 20)  # one long gap
    assert video_rate_hz(stamps) == pytest.approx(30.0, rel=1e-6)
    assert video_rate_hz(np.array([5])) == 30.0


def test_the_panel_view_fits_every_point_with_equal_scale() -> None:
    pts = np.random.default_rng(2).uniform([-2, -1, 0], [3, 1, 1.5], size=(200, 3))
    view = fit_view(pts, 540, 540)
    px = view.project(pts)
    assert px[:, 0].min() >= 0 and px[:, 0].max() <= 540 and px[:, 1].min() >= 50 and px[:, 1].max() <= 540
    # equal axes: a metre along x, y and z is as long on screen whenever seen square on
    right, up = view.basis
    assert np.linalg.norm(right) == pytest.approx(1) and np.linalg.norm(up) == pytest.approx(1)
    assert float(right @ up) == pytest.approx(0, abs=1e-12)


def test_draw_marks_outlines_the_target_in_its_own_colour() -> None:
    img = np.zeros((200, 300, 3), np.uint8)
    square = np.array([[20, 100], [60, 100], [60, 140], [20, 140]], float)
    marks = FrameMarks(0, (Mark(1, square), Mark(2, square + [150, 0])))
    draw_marks(img, marks, target_id=2)

    def near(x: int, colour: tuple[int, int, int]) -> bool:  # the edge at x, anti-aliased
        return bool(np.any(np.all(np.abs(img[120, x - 2 : x + 3].astype(int) - colour) < 30, axis=1)))

    assert near(20, MARK) and near(170, TARGET) and not near(20, TARGET) and not near(170, MARK)
