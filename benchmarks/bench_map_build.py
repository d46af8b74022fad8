"""Offline map building on real data: time per method and agreement with the reference.

* TagSLAM test_16 detections (297 frames, 5 tags, 0.16 m): build time, ms per frame, ATE RMSE of
  ``world_T_cam`` against TagSLAM's own trajectory after SE(3) alignment, reprojection RMS.
* The raspicam photo (DICT_5X5_1000, 0.14 m): build time, largest error of the marker-to-marker
  distances against the third-party reference transforms.
* The real Tello clip test.h264 (68 frames, no markers): decode + detection throughput.

Run: ``.venv/bin/python benchmarks/bench_map_build.py [--repeat 3]`` (needs ../shared/data or TELLONAV_TESTDATA).
Prints medians over the repeats.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from slam.build import BuildConfig, build_map  # noqa: E402
from slam.evaluate import ate_rmse  # noqa: E402
from slam.inputs import open_input, seconds_to_ns  # noqa: E402
from tellonav.camera import CameraModel, load_camera  # noqa: E402
from tellonav.errors import EstimatorError  # noqa: E402
from tellonav.geometry import Transform  # noqa: E402
from tellonav.testdata import testdata_dir  # noqa: E402


def read_tum_positions(path: Path) -> dict[int, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        v = line.split()
        if len(v) == 8:
            out[seconds_to_ns(v[0])] = np.array([float(x) for x in v[1:4]])
    return out


def bench_tagslam(data: Path, repeat: int) -> None:
    d = data / "tagslam_test16"
    camera = load_camera(d / "camera.yaml")
    ref = read_tum_positions(d / "reference_cam.tum")
    for method in ("batch", "isam2", "chain"):
        cfg = BuildConfig(marker_size_m=0.16, origin_id=2, origin_mount="wall", method=method)
        times, result = [], None
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = build_map(open_input(d / "detections.csv", camera=camera, detector_config=cfg.detector_config()),
                               camera, cfg)
            times.append(time.perf_counter() - t0)
        est = {p.stamp_ns: p.world_T_cam.t for p in result.trajectory}
        common = sorted(set(est) & set(ref))
        ate = ate_rmse(np.array([est[s] for s in common]), np.array([ref[s] for s in common]))
        t = statistics.median(times)
        print(f"tagslam_test16 {method:6s}: {t:.2f} s ({1000 * t / result.summary.frames_total:.1f} ms/frame), "
              f"{len(common)} poses, ATE vs TagSLAM {1000 * ate:.1f} mm, "
              f"reprojection RMS {result.summary.reprojection_rms_px:.3f} px")


def bench_raspicam(data: Path, repeat: int) -> None:
    d = data / "fiducials_photos"
    camera = CameraModel(1014.343, 1011.694, 637.246, 469.566, (0.15701, -0.28627, -5.6e-5, 0.00159, 0.0), 1280, 960)
    ref = {}
    for line in (d / "aruco_transforms.tsv").read_text().splitlines()[1:]:
        v = line.split()
        ref[int(v[0])] = Transform.from_quat_xyzw([float(x) for x in v[4:8]], [float(x) for x in v[1:4]])
    cfg = BuildConfig(dictionary="DICT_5X5_1000", marker_size_m=0.14, origin_id=107)
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = build_map(open_input(d / "raspicam_frame.jpg"), camera, cfg)
        times.append(time.perf_counter() - t0)
    ids = result.map.ids
    worst = max(
        abs(result.map.marker(i).world_T_marker.distance_to(result.map.marker(j).world_T_marker)
            - ref[i].distance_to(ref[j]))
        for i in ids for j in ids if i < j
    )
    print(f"raspicam_frame: {statistics.median(times):.3f} s, {len(ids)} markers, "
          f"worst pairwise distance error vs reference {1000 * worst:.2f} mm")


def bench_tello_video(data: Path, repeat: int) -> None:
    path = data / "tello_video" / "test.h264"
    camera = load_camera(REPO / "config" / "cameras" / "tello.yaml")
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        # the clip shows no marker (EstimatorError at the end): what is measured is decoding + detection
        with contextlib.suppress(EstimatorError):
            build_map(open_input(path), camera, BuildConfig())
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    print(f"tello test.h264 (68 frames 960x720): decode + detect {1000 * t / 68:.1f} ms/frame")


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    data = testdata_dir()
    if not data.is_dir():
        print(f"test data not found at {data}", file=sys.stderr)
        return 1
    bench_tagslam(data, args.repeat)
    bench_raspicam(data, args.repeat)
    bench_tello_video(data, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
