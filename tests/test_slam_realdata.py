"""Real third-party data (TELLONAV_TESTDATA, default <repo>/../shared/data): photos and real detections."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
from conftest import need_testdata

from slam.detect import DetectorConfig, MarkerDetector, detections_from_corners
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.evaluate import associate, ate_rmse
from tellonav.camera import CameraModel, load_camera
from tellonav.geometry import Transform


def need(rel: str) -> Path:
    return need_testdata(rel)


def test_raspicam_frame_matches_reference_transforms():
    img = cv2.imread(str(need("fiducials_photos/raspicam_frame.jpg")))
    ref = {}
    for line in need("fiducials_photos/aruco_transforms.tsv").read_text().splitlines()[1:]:
        v = line.split()
        ref[int(v[0])] = Transform.from_quat_xyzw([float(x) for x in v[4:8]], [float(x) for x in v[1:4]])
    cam = CameraModel(1014.343, 1011.694, 637.246, 469.566, (0.15701, -0.28627, -5.6e-5, 0.00159, 0.0), 1280, 960)
    fd = MarkerDetector(DetectorConfig(dictionary="DICT_5X5_1000", marker_size_m=0.14)).detect(img, cam, 0)
    assert len(fd.detections) >= 6 and set(fd.ids) | set(fd.rejected_near_border) == set(ref)
    for d in fd.detections:
        r = ref[d.marker_id]
        # the reference's own solution is one of the two IPPE candidates, within 1 % of range
        best = min(d.candidates, key=lambda c: c.cam_T_marker.distance_to(r))
        assert best.cam_T_marker.distance_to(r) / np.linalg.norm(r.t) < 0.01
        # orientation within 1 % of a full turn (3.6 deg)
        assert best.cam_T_marker.angle_to(r) < 0.01 * 2 * math.pi
        assert len(d.candidates) == 2 and d.candidates[0].reprojection_error_px <= d.candidates[1].reprojection_error_px


def test_charuco_marker_offsets_match_the_board():
    cam = load_camera(need("calibration/charuco/tutorial_camera_charuco.yml"))
    board = cv2.aruco.CharucoBoard((5, 7), 0.04, 0.02, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))
    obj = {
        int(i): np.asarray(c).reshape(4, 3)
        for i, c in zip(board.getIds().reshape(-1), board.getObjPoints(), strict=True)
    }
    centres = {i: c.mean(axis=0) for i, c in obj.items()}
    # 27 px markers: ArUco's inward corner bias makes raw SUBPIX maps ~3.5 % too large (worst pair 10 mm);
    # the edge refinement brings the scale to ~1 % (median pair error 1.2 mm, worst 3 mm)
    det = MarkerDetector(DetectorConfig(dictionary="DICT_6X6_250", marker_size_m=0.02, edge_refine=True))
    slam = MarkerSlam(cam, EstimatorConfig(origin_id=0, origin_mount="floor", corner_sigma_px=0.3))
    for k in range(4):
        img = cv2.imread(str(need(f"calibration/charuco/img_0{k}.jpg")))
        fd = det.detect(img, cam, k * 1_000_000_000)
        assert len(fd.detections) >= 12
        assert slam.update(fd) is not None
    m = slam.current_map()
    assert len(m.markers) == 17
    # every pairwise distance between marker centres vs the board's layout (frame-independent)
    errs = []
    for a in m.markers:
        for b in m.markers:
            if a.marker_id < b.marker_id:
                est = a.world_T_marker.distance_to(b.world_T_marker)
                errs.append(abs(est - float(np.linalg.norm(centres[a.marker_id] - centres[b.marker_id]))))
    assert np.median(errs) < 0.002 and np.percentile(errs, 90) < 0.003 and max(errs) < 0.004, (
        np.median(errs),
        max(errs),
    )


def _tagslam():
    root = need("tagslam_test16")
    cam = load_camera(root / "camera.yaml")
    frames: dict[int, dict[int, np.ndarray]] = {}
    with open(root / "detections.csv") as f:
        for r in csv.DictReader(f):
            s, frac = r["stamp"].split(".")
            ns = int(s) * 10**9 + int(frac.ljust(9, "0")[:9])
            xy = [float(r[k]) for k in ("x0", "y0", "x1", "y1", "x2", "y2", "x3", "y3")]
            frames.setdefault(ns, {})[int(r["tag_id"])] = np.array(xy).reshape(4, 2)
    ref = np.loadtxt(root / "reference_cam.tum")
    return cam, frames, ref


def test_tagslam_trajectory_within_2cm_of_reference():
    cam, frames, ref = _tagslam()
    cfg = DetectorConfig(dictionary="DICT_APRILTAG_36h11", marker_size_m=0.16)
    slam = MarkerSlam(cam, EstimatorConfig(origin_id=2, origin_mount="wall", dictionary="DICT_APRILTAG_36h11"))
    est = []
    for ns, corners in sorted(frames.items()):
        e = slam.update(detections_from_corners(corners, cam, ns, (cam.width, cam.height), cfg))
        if e is not None:
            est.append((ns, e.world_T_cam.t))
    assert len(est) == len(frames) == 297
    ref_ns = np.array([round(t * 1e9) for t in ref[:, 0]])
    pairs = associate(np.array([e[0] for e in est]), ref_ns, 5_000_000)
    assert len(pairs) == len(est)
    a = np.array([est[i][1] for i, _ in pairs])
    b = ref[[j for _, j in pairs], 1:4]
    assert ate_rmse(a, b) < 0.02
    _, poses = slam.batch_optimize()
    pairs = associate(np.array([p.stamp_ns for p in poses]), ref_ns, 5_000_000)
    a = np.array([poses[i].world_T_cam.t for i, _ in pairs])
    b = ref[[j for _, j in pairs], 1:4]
    assert ate_rmse(a, b) < 0.01
    m = slam.current_map()
    assert set(m.ids) == {0, 1, 2, 3, 4} and m.anchored_at_origin
