"""Detection + MarkerSlam.update per frame (960x720, Tello camera): medians, p99, and update growth.

Detection runs on a synthetic 960x720 image with 8 markers pasted by homography (the simulator
renderer was not available when written); the estimator runs on seeded projections of a long flight
looping over the thesis course 1. Usage: .venv/bin/python benchmarks/bench_slam_speed.py [frames]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

from slam.detect import DetectorConfig, MarkerDetector, detections_from_corners
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.synthetic import look_at_path, visible_corners
from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.markers import marker_image

ROOT = Path(__file__).resolve().parents[1]


def synthetic_image(rng: np.random.Generator) -> np.ndarray:
    img = np.full((720, 960), 128, np.uint8)
    for k in range(8):
        m = marker_image("DICT_7X7_100", k + 1, 120)
        x0, y0 = 60 + (k % 4) * 220, 120 + (k // 4) * 300
        src = np.float32([[0, 0], [120, 0], [120, 120], [0, 120]])
        dst = np.float32([[x0, y0], [x0 + 110, y0 + 8], [x0 + 105, y0 + 100], [x0 - 5, y0 + 95]]) + rng.normal(
            0, 3, (4, 2)
        ).astype(np.float32)
        H = cv2.getPerspectiveTransform(src, dst)
        warped = cv2.warpPerspective(m, H, (960, 720), borderValue=0)
        mask = cv2.warpPerspective(np.full_like(m, 255), H, (960, 720)) > 0
        img[mask] = warped[mask]
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def main() -> None:
    n_frames = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    rng = np.random.default_rng(0)
    cam = load_camera(ROOT / "config/cameras/tello.yaml")
    img = synthetic_image(rng)
    for edge in (False, True):
        det = MarkerDetector(DetectorConfig(edge_refine=edge))
        ts = []
        for _ in range(60):
            t = time.perf_counter()
            fd = det.detect(img, cam, 0)
            ts.append(time.perf_counter() - t)
        print(
            f"detect edge_refine={edge}: {len(fd.detections)} markers, median {np.median(ts) * 1e3:.2f} ms, "
            f"p99 {np.percentile(ts, 99) * 1e3:.2f} ms"
        )
    course = load_course(ROOT / "config/courses/thesis1.yaml")
    targets = np.array([[m.world_T_marker.t[0], m.world_T_marker.t[1], 0.0] for m in course.markers])
    loop = look_at_path(np.vstack([targets, targets[::-1]]), [-0.3, -0.8, 0.0], 0.01, height_m=0.9)
    slam = MarkerSlam(cam, EstimatorConfig(floor=True))
    ts = np.zeros(n_frames)
    nmk = []
    for i in range(n_frames):
        wTc = loop[i % len(loop)]
        fd = detections_from_corners(visible_corners(course, cam, wTc, rng, 0.3), cam, (i + 1) * 33_000_000, (960, 720))
        nmk.append(len(fd.detections))
        t = time.perf_counter()
        slam.update(fd)
        ts[i] = time.perf_counter() - t
    seen = np.array(nmk) > 0
    print(
        f"update: {n_frames} frames, {slam.keyframe_count} keyframes, markers in view median {np.median(nmk):.0f} "
        f"max {max(nmk)}; frames with markers: median {np.median(ts[seen]) * 1e3:.2f} ms, p99 "
        f"{np.percentile(ts[seen], 99) * 1e3:.2f} ms"
    )
    for a, b in ((500, 1500), (n_frames - 1000, n_frames)):
        if b <= n_frames and a >= 0:
            w = ts[a:b][seen[a:b]]
            print(f"update median frames {a}-{b}: {np.median(w) * 1e3:.3f} ms")
    t = time.perf_counter()
    slam.current_map()
    print(f"current_map (covariances): {(time.perf_counter() - t) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
