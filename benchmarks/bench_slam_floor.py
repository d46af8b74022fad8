"""``--floor`` against no ``--floor`` on floor loops (issue 11): the map with and without the floor.

    .venv/bin/python benchmarks/bench_slam_floor.py [--noise-px 0,1.5] [--only rect-s2] [--origin 5]

Scenes (rendered once by ``tellonav sim record`` into benchmarks/.cache; the rectangle courses and
paths are written there too): ``loop16`` on its own path (0.3 m/s) and at 0.6 m/s; ``rect``: 16 floor
markers round a 2.4 x 3.4 m rectangle (marker 1 at a corner), flown along the markers at 0.4 m and
0.6 m/s with 1 m arcs round each corner marker, seeds 1-3; ``rect3x2``: 16 markers round 3 x 2 m,
each turned at random, flown at 0.6 m; ``rect-wide``: the first rectangle through a 690 px lens with
k1 -0.27 and k3 -0.012, tilted 14 deg down. Each flight's detections run through the estimator with and
without ``floor`` (online, then the batch ``map build`` writes); printed: mean marker position error
(cm) against the truth in the origin's frame, no alignment, and the largest height error. The extra
corner noise is seeded with 1 on every flight.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import slam_flights
from slam_flights import CACHE, REPO, Flight, load_flight, record, with_corner_noise

from slam.estimator import EstimatorConfig, MarkerSlam
from tellonav.camera import load_camera

WIDE_CAMERA = """image_width: 960
image_height: 720
camera_name: wide
camera_matrix: {rows: 3, cols: 3, data: [690.0, 0.0, 486.0, 0.0, 688.0, 362.0, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [-0.27, 0.09, 0.0008, -0.0012, -0.012]}
body_T_cam: {translation_m: [0.045, 0.0, 0.01], tilt_down_deg: 14.0}
"""


def rectangle(
    name: str, w: float, h: float, nx: int, ny: int, height: float, yaw_seed: int | None
) -> tuple[Path, Path]:
    """A floor loop course (marker 1 at the origin, ids round the rectangle) and its path, in the cache."""
    rng = np.random.default_rng(yaw_seed) if yaw_seed is not None else None
    pts = [(0.0, h * k / ny) for k in range(ny)] + [(w * k / nx, h) for k in range(nx)]
    pts += [(w, h - h * k / ny) for k in range(ny)] + [(w - w * k / nx, 0.0) for k in range(nx)]
    lines = [
        "format: tellonav-course/1",
        f"name: {name}",
        "dictionary: DICT_7X7_100",
        "marker_size_m: 0.0957",
        "origin_id: 1",
        f"room: {{min_m: [-1.5, -1.8, 0.0], max_m: [{w + 1.5:.2f}, {h + 1.5:.2f}, 2.5]}}",
        "start: {position_m: [0.0, -1.2, 0.0], yaw_deg: 90}",
        "markers:",
    ]
    for i, (x, y) in enumerate(pts):
        yaw = float(rng.uniform(-180, 180)) if rng is not None else 0.0
        lines.append(f"  - {{id: {i + 1}, position_m: [{x:.3f}, {y:.3f}, 0.0], rpy_deg: [0, 0, {yaw:.1f}]}}")
    course = CACHE / f"{name}.yaml"
    course.parent.mkdir(parents=True, exist_ok=True)
    course.write_text("\n".join(lines) + "\n")
    # along each side over the markers, then a 1 m arc round the corner marker (the camera on it)
    corners = [np.array(c) for c in ((0.0, h), (w, h), (w, 0.0), (0.0, 0.0))]
    inward = [np.array(v) for v in ((0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0))]
    wps = [f"  - {{position_m: [0.0, -1.2, {height}], yaw_deg: 90.0, hold_s: 1.0}}"]
    yaw = 90.0
    for c, d in zip(corners, inward, strict=True):
        a0 = math.atan2(-d[1], -d[0])
        for j in range(7):
            p = c + np.array([math.cos(a0 - j * math.pi / 12), math.sin(a0 - j * math.pi / 12)])
            y = (yaw - 15.0 * j + 180.0) % 360.0 - 180.0
            wps.append(f"  - {{position_m: [{p[0]:.3f}, {p[1]:.3f}, {height}], yaw_deg: {y:.1f}}}")
        yaw -= 90.0
    path = CACHE / f"{name}-path.yaml"
    head = ["format: tellonav-path/1", f"course: {name}", "speed_mps: 0.6", "yaw_rate_deg_s: 45", "waypoints:"]
    path.write_text("\n".join(head + wps) + "\n")
    return course, path


def scenes() -> dict[str, tuple[str, str, int, str]]:
    """name -> (course, path, seed, camera file)."""
    tello = "config/cameras/tello.yaml"
    fast = CACHE / "loop16-fast-path.yaml"
    fast.parent.mkdir(parents=True, exist_ok=True)
    fast.write_text((REPO / "config/paths/loop16.yaml").read_text().replace("speed_mps: 0.3", "speed_mps: 0.6"))
    wide = CACHE / "wide-camera.yaml"
    wide.write_text(WIDE_CAMERA)
    rect = [str(p) for p in rectangle("rect", 2.4, 3.4, 3, 5, 0.4, None)]
    rect32 = [str(p) for p in rectangle("rect3x2", 3.0, 2.0, 4, 4, 0.6, 7)]
    return {
        "loop16": ("config/courses/loop16.yaml", "config/paths/loop16.yaml", 1, tello),
        "loop16-fast": ("config/courses/loop16.yaml", str(fast), 1, tello),
        "rect-s1": (rect[0], rect[1], 1, tello),
        "rect-s2": (rect[0], rect[1], 2, tello),
        "rect-s3": (rect[0], rect[1], 3, tello),
        "rect3x2": (rect32[0], rect32[1], 1, tello),
        "rect-wide": (rect[0], rect[1], 1, str(wide)),
    }


def map_errors(flight: Flight, frames, config: EstimatorConfig, origin: int) -> tuple[float, float, float, float]:
    """(online mean, batch mean, online max height, batch max height) marker errors in cm."""
    origin_T_world = flight.course.marker(origin).world_T_marker.inverse()
    slam = MarkerSlam(flight.camera, config)
    for f, st in zip(frames, flight.states, strict=True):
        slam.update(f, st)
    out = []
    for m in (slam.current_map(), slam.batch_optimize(covariances=False, frame_covariances=False)[0]):
        d = np.array(
            [
                mm.world_T_marker.t - (origin_T_world * flight.course.marker(mm.marker_id).world_T_marker).t
                for mm in m.markers
            ]
        )
        out.append((100 * float(np.mean(np.linalg.norm(d, axis=1))), 100 * float(np.max(np.abs(d[:, 2])))))
    return out[0][0], out[1][0], out[0][1], out[1][1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--noise-px", default="0,1.5", help="extra corner noise, px (seeded), comma-separated")
    ap.add_argument("--only", default="")
    ap.add_argument("--origin", type=int, default=1, help="the origin marker (not the first one seen: >1)")
    args = ap.parse_args()
    print("scene          noise  no floor: online batch (max height)   --floor: online batch (max height)   cm")
    for name, (course, path, seed, cam) in scenes().items():
        if args.only and name != args.only:
            continue
        log = record(course, path, seed, CACHE / f"floor-{name}.mcap", ("--camera", cam))
        slam_flights.load_camera = lambda _p, cam=cam: load_camera(REPO / cam)  # load_flight's camera
        flight = load_flight(name, course, log)
        for noise in (float(x) for x in args.noise_px.split(",")):
            frames = with_corner_noise(flight, noise, 1) if noise > 0 else flight.frames
            a = map_errors(flight, frames, EstimatorConfig(origin_id=args.origin), args.origin)
            b = map_errors(flight, frames, EstimatorConfig(origin_id=args.origin, floor=True), args.origin)
            print(
                f"{name:14s} {noise:4.1f}   {a[0]:6.2f} {a[1]:6.2f} ({a[2]:.2f} {a[3]:.2f})"
                f"                {b[0]:6.2f} {b[1]:6.2f} ({b[2]:.2f} {b[3]:.2f})",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
