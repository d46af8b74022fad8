"""Accuracy on real third-party data ($TELLONAV_TESTDATA, default ../shared/data).

    .venv/bin/python benchmarks/bench_slam_realdata.py

- fiducials_photos/raspicam_frame.jpg: camera-to-marker transforms against aruco_transforms.tsv
  (target: within 1 %), from the estimator's map of that one photo and from the raw best IPPE candidate;
- calibration/charuco: marker-to-marker offsets against the board's layout (target: within 2 mm);
- tagslam_test16/detections.csv: world_T_cam against TagSLAM's reference_cam.tum (target: 2 cm RMSE,
  after an SE(3) alignment since the two world frames differ).
"""

from __future__ import annotations

import math
import sys

import cv2
import numpy as np

from slam.detect import DetectorConfig, MarkerDetector
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.evaluate import associate, ate_rmse
from slam.inputs import open_input
from tellonav.camera import CameraModel, load_camera
from tellonav.geometry import Transform
from tellonav.testdata import testdata_dir

DATA = testdata_dir()


def raspicam() -> None:
    img = cv2.imread(str(DATA / "fiducials_photos/raspicam_frame.jpg"))
    ref = {}
    for line in (DATA / "fiducials_photos/aruco_transforms.tsv").read_text().splitlines()[1:]:
        v = line.split()
        ref[int(v[0])] = Transform.from_quat_xyzw([float(x) for x in v[4:8]], [float(x) for x in v[1:4]])
    cam = CameraModel(1014.343, 1011.694, 637.246, 469.566, (0.15701, -0.28627, -5.6e-5, 0.00159, 0.0), 1280, 960)
    fd = MarkerDetector(DetectorConfig(dictionary="DICT_5X5_1000", marker_size_m=0.14)).detect(img, cam, 0)
    slam = MarkerSlam(cam, EstimatorConfig(origin_id=107, dictionary="DICT_5X5_1000"))
    est = slam.update(fd)
    slam.resolve_pending()  # one photo: no later view will confirm a pending marker (as map build does)
    m = slam.current_map()
    print(f"raspicam_frame.jpg: {len(fd.detections)} markers used, border rule dropped {list(fd.rejected_near_border)}")
    print("   id   map: translation err (% of range)  angle (deg)   raw best IPPE: translation %  angle")
    for d in fd.detections:
        r = ref[d.marker_id]
        rng = float(np.linalg.norm(r.t))
        raw = d.candidates[0].cam_T_marker
        line = f"  {d.marker_id:4d}"
        if est is not None and d.marker_id in m.ids:
            mine = est.world_T_cam.inverse() * m.marker(d.marker_id).world_T_marker
            pad = " " * 22
            line += f"   {100 * mine.distance_to(r) / rng:6.2f} %{pad}{math.degrees(mine.angle_to(r)):5.2f}"
        else:
            line += "   (not mapped)                                "
        line += f"         {100 * raw.distance_to(r) / rng:6.2f} %        {math.degrees(raw.angle_to(r)):5.2f}"
        print(line)


def charuco() -> None:
    cam = load_camera(DATA / "calibration/charuco/tutorial_camera_charuco.yml")
    board = cv2.aruco.CharucoBoard((5, 7), 0.04, 0.02, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))
    centres = {
        int(i): np.asarray(c).reshape(4, 3).mean(axis=0)
        for i, c in zip(board.getIds().reshape(-1), board.getObjPoints(), strict=True)
    }
    for refine in (False, True):
        det = MarkerDetector(DetectorConfig(dictionary="DICT_6X6_250", marker_size_m=0.02, edge_refine=refine))
        slam = MarkerSlam(cam, EstimatorConfig(origin_id=0, corner_sigma_px=0.3, dictionary="DICT_6X6_250"))
        for k in range(4):
            slam.update(det.detect(cv2.imread(str(DATA / f"calibration/charuco/img_0{k}.jpg")), cam, k * 10**9))
        m = slam.current_map()
        errs = [
            abs(
                a.world_T_marker.distance_to(b.world_T_marker)
                - float(np.linalg.norm(centres[a.marker_id] - centres[b.marker_id]))
            )
            for a in m.markers
            for b in m.markers
            if a.marker_id < b.marker_id
        ]
        print(
            f"charuco ({'edge-refined' if refine else 'SUBPIX only '}): {len(m.markers)} markers, pairwise offset "
            f"error median {1000 * np.median(errs):.2f} mm, 90th pct {1000 * np.percentile(errs, 90):.2f} mm, "
            f"max {1000 * max(errs):.2f} mm"
        )


def tagslam() -> None:
    root = DATA / "tagslam_test16"
    cam = load_camera(root / "camera.yaml")
    ref = np.loadtxt(root / "reference_cam.tum")
    ref_ns = np.array([round(t * 1e9) for t in ref[:, 0]])
    cfg = DetectorConfig(dictionary="DICT_APRILTAG_36h11", marker_size_m=0.16)
    slam = MarkerSlam(cam, EstimatorConfig(origin_id=2, origin_mount="wall", dictionary="DICT_APRILTAG_36h11"))
    online = []
    frames = list(open_input(root / "detections.csv", camera=cam, detector_config=cfg))  # map build's reader
    for item in frames:
        e = slam.update(item.detections)
        if e is not None:
            online.append((item.stamp_ns, e.world_T_cam.t))
    _, batch = slam.batch_optimize()
    for label, traj in (("online", online), ("batch", [(p.stamp_ns, p.world_T_cam.t) for p in batch])):
        pairs = associate(np.array([t[0] for t in traj]), ref_ns, 5_000_000)
        a = np.array([traj[i][1] for i, _ in pairs])
        b = ref[[j for _, j in pairs], 1:4]
        print(
            f"tagslam_test16 {label}: {len(pairs)}/{len(frames)} frames, ATE against TagSLAM "
            f"{1000 * ate_rmse(a, b):.1f} mm RMSE (SE(3)-aligned)"
        )


def main() -> int:
    if not DATA.is_dir():
        print(f"no real data at {DATA}; set TELLONAV_TESTDATA")
        return 1
    raspicam()
    charuco()
    tagslam()
    return 0


if __name__ == "__main__":
    sys.exit(main())
