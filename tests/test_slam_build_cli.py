"""``tellonav map build`` / ``map export`` as a user runs them: real third-party data end to end (as
subprocesses), and bad inputs with their messages and exit codes."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, run_tellonav

from slam.export import read_aruco, read_fiducials, read_tagslam
from slam.mapfile import load_map
from tellonav.cli import main
from tellonav.geometry import Transform

RASPICAM_YAML = """image_width: 1280
image_height: 960
camera_name: raspicam
camera_matrix: {rows: 3, cols: 3, data: [1014.343, 0.0, 637.246, 0.0, 1011.694, 469.566, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0.15701, -0.28627, -5.6e-5, 0.00159, 0.0]}
"""


def tellonav(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return run_tellonav(*args, timeout_s=180)


def read_tum(path: Path) -> dict[int, Transform]:
    from slam.inputs import seconds_to_ns

    out = {}
    for line in path.read_text().splitlines():
        v = line.split()
        assert len(v) == 8, line
        out[seconds_to_ns(v[0])] = Transform.from_quat_xyzw([float(x) for x in v[4:8]], [float(x) for x in v[1:4]])
    return out


def test_tagslam_detections_csv_end_to_end(testdata: Path, tmp_path: Path) -> None:
    d = testdata / "tagslam_test16"
    r = tellonav("map", "build", d / "detections.csv", "--camera", d / "camera.yaml", "--marker-size", "0.16",
                 "--origin", "2", "--origin-mount", "wall", "--map", tmp_path / "map.yaml",
                 "--trajectory", tmp_path / "cam.tum")
    assert r.returncode == 0, r.stderr
    assert "frames: 297 total, 297 used" in r.stdout
    assert "rejected by the border rule" in r.stdout and "reprojection: RMS" in r.stdout
    m = load_map(tmp_path / "map.yaml")
    assert m.ids == (0, 1, 2, 3, 4) and m.origin_id == 2 and all(x.size_m == 0.16 for x in m.markers)
    # the origin tag is the world, turned up onto the wall: its x stays x, its face (z) looks along -y
    assert m.marker(2).world_T_marker.distance_to(Transform.identity()) < 1e-3
    assert np.allclose(m.marker(2).world_T_marker.R[:, 2], [0, -1, 0], atol=1e-3)
    # five tags in a line on the wall (README): all at z ~ 0 of the wall plane, spread along x
    xs = sorted(x.world_T_marker.t[0] for x in m.markers)
    assert xs[-1] - xs[0] > 1.0
    assert max(abs(x.world_T_marker.t[1]) for x in m.markers) < 0.05
    est = read_tum(tmp_path / "cam.tum")
    ref = read_tum(d / "reference_cam.tum")
    assert len(est) == 297
    common = sorted(set(est) & set(ref))
    assert len(common) == 297
    from slam.evaluate import ate_rmse

    rmse = ate_rmse(np.array([est[s].t for s in common]), np.array([ref[s].t for s in common]))
    assert rmse < 0.02, rmse

    # the exports of that map, through the same command line (in-process: no new physics to test)
    for fmt in ("aruco", "tagslam", "fiducials", "json"):
        out = tmp_path / f"map.{fmt}"
        assert main(["map", "export", str(tmp_path / "map.yaml"), "--format", fmt, "--out", str(out)]) == 0
    _, aruco = read_aruco((tmp_path / "map.aruco").read_text())
    tags = {t.marker_id: t for t in read_tagslam((tmp_path / "map.tagslam").read_text())}
    fids = {f.marker_id: f for f in read_fiducials((tmp_path / "map.fiducials").read_text())}
    for a in aruco:
        truth = m.marker(a.marker_id).world_T_marker
        assert a.world_T_marker.distance_to(truth) < 1e-9 and a.size_m == pytest.approx(0.16)
        assert tags[a.marker_id].world_T_marker.distance_to(truth) < 1e-9
        assert fids[a.marker_id].world_T_marker.distance_to(truth) < 1e-6
        assert fids[a.marker_id].world_T_marker.angle_to(truth) < math.radians(1e-4)


def test_raspicam_photo_end_to_end(testdata: Path, tmp_path: Path) -> None:
    d = testdata / "fiducials_photos"
    cam = tmp_path / "raspicam.yaml"
    cam.write_text(RASPICAM_YAML)
    r = tellonav("map", "build", d / "raspicam_frame.jpg", "--camera", cam, "--dictionary", "DICT_5X5_1000",
                 "--marker-size", "0.14", "--origin", "107", "--map", tmp_path / "map.yaml",
                 "--trajectory", tmp_path / "cam.tum")
    assert r.returncode == 0, r.stderr
    # 103 touches the image border: the thesis's 2 % rule drops it, and the summary says so
    assert "rejected by the border rule (id: detections): 103: 1" in r.stdout
    m = load_map(tmp_path / "map.yaml")
    assert m.ids == (100, 106, 107, 110, 111, 112) and m.anchored_at_origin
    # the third-party detector's camera_T_marker (aruco_transforms.tsv): same geometry
    ref = {}
    for line in (d / "aruco_transforms.tsv").read_text().splitlines()[1:]:
        v = line.split()
        ref[int(v[0])] = Transform.from_quat_xyzw([float(x) for x in v[4:8]], [float(x) for x in v[1:4]])
    for i in m.ids:
        for j in m.ids:
            if i < j:
                d_map = m.marker(i).world_T_marker.distance_to(m.marker(j).world_T_marker)
                # the reference comes from ArUco's own corners, biased toward the marker centre (1-3.5 % too
                # far, ECOSYSTEM-NOTES); our edge-refined corners are not: 100 (2.8 m away) differs by ~1 %
                d_ref = ref[i].distance_to(ref[j])
                assert abs(d_map - d_ref) < 0.005 + 0.012 * d_ref, (i, j)
    ((stamp, world_T_cam),) = read_tum(tmp_path / "cam.tum").items()
    assert stamp == 0
    cam_T_107 = world_T_cam.inverse()  # world = marker 107's frame (floor mount)
    assert cam_T_107.distance_to(ref[107]) < 0.003
    # one 14 cm marker's orientation rests on its corners: the edge-refined ones move it 0.7 deg from
    # ArUco's (the reference's) own; without edge refinement the two agree within 0.06 deg
    assert cam_T_107.angle_to(ref[107]) < math.radians(1.0)


def test_border_margin_keeps_the_marker_a_single_photo_loses(
    testdata: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    photo = testdata / "fiducials_photos" / "raspicam_frame.jpg"
    cam = tmp_path / "raspicam.yaml"
    cam.write_text(RASPICAM_YAML)
    common: list[str | Path] = [photo, "--camera", cam, "--dictionary", "DICT_5X5_1000", "--marker-size", "0.14"]
    common += ["--origin", "107"]

    def build(out: Path, *extra: str) -> int:
        return main([str(a) for a in ["map", "build", *common, *extra, "--map", out]])

    # the default (the thesis's 2 %) drops 103, whose corner is 10 px from the left edge, and names it
    assert build(tmp_path / "m2.yaml") == 0
    out = capsys.readouterr().out
    assert "rejected by the border rule (id: detections): 103: 1 (a corner within 2 % of the image's edge; " \
        "--border-margin 0 keeps them)" in out
    assert load_map(tmp_path / "m2.yaml").ids == (100, 106, 107, 110, 111, 112)
    # margin 0: the rule is off and all seven are mapped
    assert build(tmp_path / "m0.yaml", "--border-margin", "0") == 0
    out = capsys.readouterr().out
    assert "markers: 7 mapped" in out and "border rule" not in out
    m = load_map(tmp_path / "m0.yaml")
    assert m.ids == (100, 103, 106, 107, 110, 111, 112)
    # 103 where the third-party detector put it, relative to the origin 107: within 2 %. Its corners are
    # ArUco's, biased toward the centre (1-3.5 % too far, ECOSYSTEM-NOTES); 103 is 2.9 m away at the
    # picture's edge, where the lens distorts most (measured: 1.5 % nearer than the reference)
    ref = {}
    for line in (photo.parent / "aruco_transforms.tsv").read_text().splitlines()[1:]:
        v = line.split()
        ref[int(v[0])] = Transform.from_quat_xyzw([float(x) for x in v[4:8]], [float(x) for x in v[1:4]])
    d_map = m.marker(103).world_T_marker.distance_to(m.marker(107).world_T_marker)
    d_ref = ref[103].distance_to(ref[107])
    assert abs(d_map - d_ref) < 0.02 * d_ref, (d_map, d_ref)
    # a wider margin drops more; one outside [0, 0.25] is refused before anything is read
    assert build(tmp_path / "m.yaml", "--border-margin", "0.2") == 0
    assert len(load_map(tmp_path / "m.yaml").ids) < 6
    capsys.readouterr()
    code, err = run_main(capsys, "map", "build", *common, "--border-margin", "0.3", "--map", tmp_path / "x.yaml")
    assert code == 2 and "--border-margin: must be a finite number in [0, 0.25]" in err
    assert not (tmp_path / "x.yaml").exists()


def test_progress_bar_on_a_terminal_and_not_in_a_pipe(testdata: Path, tmp_path: Path) -> None:
    import os
    import pty
    import threading

    d = testdata / "tagslam_test16"
    cmd = [sys.executable, "-m", "tellonav.cli", "map", "build", str(d / "detections.csv"), "--camera",
           str(d / "camera.yaml"), "--marker-size", "0.16", "--origin", "2", "--map", str(tmp_path / "m.yaml")]
    master, slave = pty.openpty()
    seen = bytearray()

    def read() -> None:  # drain the terminal while the build runs, so the child never blocks on it
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # EIO: the child closed its end
                return
            if not chunk:
                return
            seen.extend(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        r = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=slave, text=True, timeout=180)
    finally:
        os.close(slave)
    reader.join(timeout=10)
    os.close(master)
    assert r.returncode == 0
    bar = seen.decode(errors="replace")
    assert "map build" in bar and "297/297" in bar and "frames" in bar, bar
    assert "markers: 5 mapped" in r.stdout and "297/297" not in r.stdout  # the summary, without the bar
    # a pipe (and --quiet) gets no bar
    r = tellonav(*cmd[3:])
    assert r.returncode == 0 and r.stderr == "" and "markers: 5 mapped" in r.stdout


def test_bad_inputs_exit_non_zero_with_a_clear_message(testdata: Path, tmp_path: Path) -> None:
    tello = REPO / "config" / "cameras" / "tello.yaml"
    out = tmp_path / "m.yaml"
    # an unreadable video: a real Tello capture that starts mid-stream, without SPS/PPS/keyframe
    r = tellonav("map", "build", testdata / "tello_video" / "file.h264", "--camera", tello, "--map", out)
    assert r.returncode == 1
    assert r.stderr.startswith("tellonav: error: ") and "file.h264: the video contains no decodable picture" in r.stderr
    assert not out.exists()
    # no marker at all: the real Tello clip shows none of DICT_7X7_100
    r = tellonav("map", "build", testdata / "tello_video" / "temp.h264", "--camera", tello, "--map", out)
    assert r.returncode == 1
    assert "tellonav: error: no DICT_7X7_100 marker found in 4 frames" in r.stderr
    assert not out.exists()


def run_main(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, str]:
    try:
        code = main([str(a) for a in args])
    except SystemExit as e:  # argparse refused an option (exit 2, one line)
        code = int(e.code or 0)
    return code, capsys.readouterr().err


def test_bad_arguments(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    tello = REPO / "config" / "cameras" / "tello.yaml"
    img = tmp_path / "a.png"
    import cv2

    cv2.imwrite(str(img), np.full((720, 960, 3), 200, np.uint8))
    out = tmp_path / "m.yaml"
    code, err = run_main(capsys, "map", "build", img, "--camera", tello, "--marker-size", "0", "--map", out)
    assert code == 2 and "map build: error: --marker-size: must be a finite number in [0.01, 2] m, got 0" in err
    code, err = run_main(capsys, "map", "build", img, "--camera", tello, "--marker-size", "-0.1", "--map", out)
    assert code == 2 and "--marker-size: must be a finite number in [0.01, 2] m, got -0.1" in err
    code, err = run_main(capsys, "map", "build", img, "--camera", tello, "--marker-sizes", "3=0", "--map", out)
    assert code == 2 and "--marker-sizes: size of id 3 must be a finite number in [0.01, 2] m, got 0" in err
    code, err = run_main(capsys, "map", "build", img, "--camera", tello, "--dictionary", "DICT_6X6_7", "--map", out)
    assert code == 1 and "tellonav: error: --dictionary: unknown dictionary 'DICT_6X6_7'" in err
    broken = tmp_path / "nocam.yaml"
    broken.write_text("image_width: 960\nimage_height: 720\ndistortion_model: plumb_bob\n")
    code, err = run_main(capsys, "map", "build", img, "--camera", broken, "--map", out)
    assert code == 1 and "nocam.yaml:1: (top level): required field 'camera_matrix' is missing" in err
    code, err = run_main(capsys, "map", "build", tmp_path / "nothing.mp4", "--camera", tello, "--map", out)
    assert code == 1 and "nothing.mp4: no such file or folder" in err
    (tmp_path / "empty").mkdir()
    code, err = run_main(capsys, "map", "build", tmp_path / "empty", "--camera", tello, "--map", out)
    assert code == 1 and "empty: the folder has no images" in err
    csv = tmp_path / "d.csv"
    csv.write_text("stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3\n0.1,1,1,2,3,4,5,6,7,8\n0.2,1,1,2,3\n")
    code, err = run_main(capsys, "map", "build", csv, "--camera", tello, "--map", out)
    assert code == 1 and "d.csv:3: expected 10 comma-separated fields" in err
    code, err = run_main(capsys, "map", "build", img, "--camera", tello, "--map", out, "--quiet")
    assert code == 1 and "no DICT_7X7_100 marker found in 1 frames" in err
    assert not out.exists()


def test_export_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: tellonav-map/1\nframe: world\ndictionary: DICT_7X7_100\norigin_id: 1\nmarkers: []\n")
    code, err = run_main(capsys, "map", "export", bad, "--format", "json")
    assert code == 1 and "bad.yaml:5: markers: the map has no markers" in err
    with pytest.raises(SystemExit) as e:
        main(["map", "export", str(bad), "--format", "csv"])
    assert e.value.code == 2  # argparse: invalid choice


def test_aruco_export_writes_the_dictionary_aruco_lacks(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from slam.export import aruco_dictionary_text
    from slam.mapfile import save_map
    from slam.types import MapEstimate, MarkerEstimate

    marker = MarkerEstimate(1, 0.0957, Transform.identity(), np.zeros((6, 6)))
    save_map(MapEstimate(1, "DICT_7X7_100", (marker,)), tmp_path / "m7.yaml")
    out = tmp_path / "maps" / "room.yml"
    out.parent.mkdir()
    assert main(["map", "export", str(tmp_path / "m7.yaml"), "--format", "aruco", "--out", str(out)]) == 0
    dict_file = out.parent / "DICT_7X7_100.dict"
    # beside the map, named by its absolute path: aruco opens it relative to the working directory
    assert dict_file.read_text() == aruco_dictionary_text("DICT_7X7_100")
    name, markers = read_aruco(out.read_text())
    assert name == str(dict_file.resolve()) and Path(name).is_absolute() and [m.marker_id for m in markers] == [1]
    assert f"wrote its dictionary file {dict_file.resolve()}" in capsys.readouterr().err
    # to stdout: the dictionary goes to the working directory, the map (alone) to stdout
    monkeypatch.chdir(out.parent)
    dict_file.unlink()
    assert main(["map", "export", str(tmp_path / "m7.yaml"), "--format", "aruco"]) == 0
    assert read_aruco(capsys.readouterr().out)[0] == str(dict_file.resolve()) and dict_file.is_file()
    # AprilTag 36h11 is aruco's own TAG36h11: no file
    save_map(MapEstimate(1, "DICT_APRILTAG_36h11", (marker,)), tmp_path / "tag.yaml")
    tag_out = tmp_path / "tag_only" / "tag.yml"
    tag_out.parent.mkdir()
    assert main(["map", "export", str(tmp_path / "tag.yaml"), "--format", "aruco", "--out", str(tag_out)]) == 0
    assert read_aruco(tag_out.read_text())[0] == "TAG36h11"
    assert sorted(p.name for p in tag_out.parent.iterdir()) == ["tag.yml"] and capsys.readouterr().err == ""


def test_export_to_stdout(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from slam.mapfile import save_map
    from slam.types import MapEstimate, MarkerEstimate

    m = MapEstimate(1, "DICT_7X7_100", (MarkerEstimate(1, 0.0957, Transform.identity(), np.zeros((6, 6))),))
    save_map(m, tmp_path / "m.yaml")
    assert main(["map", "export", str(tmp_path / "m.yaml"), "--format", "fiducials"]) == 0
    line = capsys.readouterr().out.strip()
    assert [float(v) for v in line.split()] == [1, 0, 0, 0, 0, 0, 0, 0, 1]
