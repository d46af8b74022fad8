"""Detection + MarkerSlam.update per frame (960x720, Tello camera): medians, p99, their sum, and growth.

Part 1 renders a flight with the simulator renderer (noise 2 grey levels) over a 4 x 2 grid of the
course-2 floor markers 0.4 m apart (the thesis courses are too sparse for 8 markers in one 55 deg view),
the camera wobbling 1.2-1.6 m above it looking down so that 5 to 8 markers are in view, and times on
the SAME frames: detection with the default config (edge refinement on), detection
without edge refinement, the edge refinement alone, MarkerSlam.update, and detection + update.
It also reports the corner accuracy against the renders' geometric truth.
Then the live service's schedule on the same renders arriving at 30 fps (newest frame only): frame ->
pose with the pose published after the whole step, and after localisation with the map's update
following it (issue 11), and the frames skipped.
Part 2 runs the estimator alone on seeded projections of a long flight looping over the thesis course 1
(update cost growth). Usage: .venv/bin/python benchmarks/bench_slam_speed.py [frames_part1] [frames_part2]
Wall-clock times: on a loaded machine they grow; run it on an idle one.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from slam.detect import DetectorConfig, MarkerDetector, detections_from_corners
from slam.edges import refine_corners_by_edges_batch
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.inputs import InputFrame
from slam.pipeline import SlamPipeline
from slam.synthetic import look_at, look_at_path, visible_corners
from tellonav.camera import load_camera
from tellonav.course import CourseMarker, load_course
from tellonav.geometry import Transform
from tellonav.sim.render import Renderer, RenderOptions

ROOT = Path(__file__).resolve().parents[1]


def stats(ms: np.ndarray) -> str:
    return f"median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms"


def rendered_flight(n_frames: int):
    """(image BGR, true corners by id) along a wobbling look-down flight over an 8-marker floor grid."""
    cam = load_camera(ROOT / "config/cameras/tello.yaml")
    thesis2 = load_course(ROOT / "config/courses/rect13.yaml")
    grid = tuple(
        CourseMarker(
            m.marker_id, "forward", Transform.from_rpy(0, 0, 0, [0.4 * (i % 4), 0.4 * (i // 4), 0.0]), m.size_m
        )
        for i, m in enumerate(thesis2.markers[:8])
    )
    course = replace(thesis2, markers=grid)
    renderer = Renderer(course, cam, RenderOptions(noise_sigma=2.0))
    rng = np.random.default_rng(0)
    out = []
    centre = np.array([0.6, 0.2, 0.0])
    for k in range(n_frames):
        a = 2 * math.pi * k / n_frames
        target = centre + np.array([0.25 * math.cos(a), 0.15 * math.sin(2 * a), 0.0])
        pos = centre + np.array([0.3 * math.cos(a + 0.5), -0.5 + 0.2 * math.sin(a), 1.4 + 0.2 * math.sin(3 * a)])
        world_T_cam = look_at(pos, target)
        truth = visible_corners(course, cam, world_T_cam, margin_px=0.0, min_side_px=0.0)
        out.append((renderer.render(world_T_cam, rng), truth))
    return cam, course, out


def part1(n_frames: int) -> None:
    cam, course, frames = rendered_flight(n_frames)
    det_edge = MarkerDetector(DetectorConfig())
    det_plain = MarkerDetector(DetectorConfig(edge_refine=False))
    det_old = MarkerDetector(
        DetectorConfig(
            edge_refine=False, threshold_windows_px=(3, 13, 23), pixels_per_cell=4, ignored_margin_per_cell=0.13
        )
    )
    slam = MarkerSlam(cam, EstimatorConfig(floor=True, origin_id=course.origin_id))
    t_edge, t_plain, t_old, t_ref, t_upd, n_mk = [], [], [], [], [], []
    radial = {"SUBPIX": [], "edge": []}
    sq = {"SUBPIX": [], "edge": []}
    found = {"old": 0, "SUBPIX": 0, "edge": 0}
    for i, (img, truth) in enumerate(frames):
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        t = time.perf_counter()
        fd = det_edge.detect(img, cam, (i + 1) * 33_000_000)
        t_edge.append(time.perf_counter() - t)
        t = time.perf_counter()
        slam.update(fd)
        t_upd.append(time.perf_counter() - t)
        t = time.perf_counter()
        plain = det_plain.detect(img, cam, 0)
        t_plain.append(time.perf_counter() - t)
        t = time.perf_counter()
        old = det_old.detect(img, cam, 0)
        t_old.append(time.perf_counter() - t)
        if plain.detections:
            corners = np.stack([d.corners_px for d in plain.detections])
            t = time.perf_counter()
            refine_corners_by_edges_batch(gray, corners, cam)
            t_ref.append(time.perf_counter() - t)
        n_mk.append(len(fd.detections))
        found["old"] += len(old.detections)
        for name, f in (("SUBPIX", plain), ("edge", fd)):
            found[name] += len(f.detections)
            for d in f.detections:
                g = truth[d.marker_id]
                out = (g - g.mean(axis=0)) / np.linalg.norm(g - g.mean(axis=0), axis=1)[:, None]
                radial[name].extend(np.sum((d.corners_px - g) * out, axis=1))
                sq[name].extend(np.sum((d.corners_px - g) ** 2, axis=1))
    ms = {k: np.array(v) * 1e3 for k, v in (("e", t_edge), ("p", t_plain), ("o", t_old), ("r", t_ref), ("u", t_upd))}
    print(
        f"rendered flight: {n_frames} frames, markers detected per frame median {np.median(n_mk):.0f}, "
        f"max {max(n_mk)}; markers found: default {found['edge']}, OpenCV-default params {found['old']}"
    )
    print(f"detect, OpenCV default parameters (3 threshold passes, SUBPIX): {stats(ms['o'])}")
    print(f"detect, tuned, no edge refinement:                           {stats(ms['p'])}")
    print(f"detect, tuned + edge refinement (default):                   {stats(ms['e'])}")
    print(f"edge refinement alone (all markers of a frame):              {stats(ms['r'])}")
    print(f"MarkerSlam.update:                                           {stats(ms['u'])}")
    print(f"detect + update:                                             {stats(ms['e'] + ms['u'])}")
    for name in ("SUBPIX", "edge"):
        print(
            f"corners {name:6s}: mean radial error {np.mean(radial[name]):+.3f} px (+ outward), "
            f"RMS {math.sqrt(np.mean(sq[name])):.3f} px"
        )
    # the refinement's cost against the number of markers, on one frame's markers repeated
    img, _ = max(frames, key=lambda f: len(f[1]))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    corners = np.stack([d.corners_px for d in det_plain.detect(gray, cam, 0).detections])
    for n in (1, 4, 8):
        batch = np.concatenate([corners] * (n // len(corners) + 1))[:n]
        ts = []
        for _ in range(100):
            t = time.perf_counter()
            refine_corners_by_edges_batch(gray, batch, cam)
            ts.append(time.perf_counter() - t)
        print(f"edge refinement of {n} markers: {stats(np.array(ts) * 1e3)}")
    # process time as well: on a machine other work loads, it is what the steps would take alone
    for clock in (time.perf_counter, time.process_time):
        for split in (False, True):
            live_schedule(cam, course, [img for img, _ in frames], split, clock)


def live_schedule(
    cam, course, images: list[np.ndarray], split: bool, clock=time.perf_counter, fps: float = 30.0
) -> None:
    """The live service's frame -> pose latency on the same renders, arriving at ``fps`` on a virtual
    clock: the service takes the newest frame that has arrived when it is free (the ones before it are
    skipped) and spends the measured time on it. ``split``: the pose is published after detection and
    ``SlamPipeline.localise``, the map's update (iSAM2, the map's marginals) follows it (issue 11);
    otherwise after the whole ``step`` with the new map, as the service did before. Not included: H.264
    decoding (another thread), zenoh, the flight log. ``clock``: wall (``perf_counter``) or this
    process's CPU time (``process_time``: what the steps cost without the waits other processes cause)."""
    pipeline = SlamPipeline(cam, DetectorConfig(), EstimatorConfig(floor=True, origin_id=course.origin_id))
    period = 1.0 / fps
    free_at, i, skipped = 0.0, 0, 0
    latency, after_pose = [], []
    while i < len(images):
        arrival = i * period
        if free_at > arrival:  # busy when it came: the newest frame by then is the one taken
            newest = min(len(images) - 1, int(free_at / period))
            skipped += newest - i
            i, arrival = newest, newest * period
        start = max(free_at, arrival)
        item = InputFrame(round(arrival * 1e9), image=images[i])
        t = clock()
        if split:
            pipeline.localise(item)
            pose_s = clock() - t
            pipeline.update_map()
        else:
            pipeline.step(item)
            pose_s = clock() - t
        busy_s = clock() - t
        latency.append(start - arrival + pose_s)
        after_pose.append(busy_s - pose_s)
        free_at = start + busy_s
        i += 1
    ms = np.array(latency) * 1e3
    what = "pose after localise, map update after it" if split else "pose after the whole step (before issue 11)"
    print(
        f"live schedule at {fps:.0f} fps, {clock.__name__}, {what}: frame -> pose {stats(ms)}, {skipped} of "
        f"{len(images)} frames skipped; after the pose: {stats(np.array(after_pose) * 1e3)}"
    )


def part2(n_frames: int) -> None:
    rng = np.random.default_rng(0)
    cam = load_camera(ROOT / "config/cameras/tello.yaml")
    course = load_course(ROOT / "config/courses/u9.yaml")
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


def main() -> None:
    part1(int(sys.argv[1]) if len(sys.argv) > 1 else 240)
    part2(int(sys.argv[2]) if len(sys.argv) > 2 else 20000)


if __name__ == "__main__":
    main()
