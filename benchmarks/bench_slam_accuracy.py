"""Accuracy of the iSAM2 estimator (online and batch) against the thesis's chain method, on simulated
flights with ground truth: thesis course 2, a 16-marker loop, a 30-marker corridor (with --floor).

    .venv/bin/python benchmarks/bench_slam_accuracy.py [--noise-px 1.5] [--only corridor30]

Flights are rendered once by ``tellonav sim record`` (cached in benchmarks/.cache). Detected corners get
extra seeded Gaussian noise (``--noise-px``) so single-frame marker poses scatter like the thesis's
(about ±5 cm at a metre); the script measures and prints that scatter. ATE is the RMSE of world_T_cam
positions against the truth, in the course's world frame (marker 1's), without alignment.
Writes docs/corridor_error_noise<N>px.png (error marker by marker).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from slam_flights import CACHE, REPO, Flight, load_flight, map_scale, marker_errors, record, with_corner_noise

from slam.chain import ChainConfig, ChainSlam
from slam.estimator import EstimatorConfig, MarkerSlam

FLIGHTS = {
    "rect13": ("config/courses/rect13.yaml", "config/paths/rect13.yaml"),
    "loop16": ("config/courses/loop16.yaml", "config/paths/loop16.yaml"),
    "corridor30": ("config/courses/corridor30.yaml", "config/paths/corridor30.yaml"),
}


def ate(est: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> float:
    keys = [k for k in est if k in truth]
    if not keys:
        return float("nan")
    d = np.array([est[k] - truth[k] for k in keys])
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def single_frame_scatter(flight: Flight, frames) -> tuple[float, int]:
    """Std of single-frame camera-to-marker distance error for markers seen at 0.8-1.2 m (m)."""
    errs = []
    for f, truth in zip(frames, flight.world_T_cam_true, strict=True):
        for d in f.detections:
            true_cam_T_m = truth.inverse() * flight.course.marker(d.marker_id).world_T_marker
            r = np.linalg.norm(true_cam_T_m.t)
            if 0.8 < r < 1.2 and d.candidates:
                errs.append(np.linalg.norm(d.candidates[0].cam_T_marker.t) - r)
    return (float(np.std(errs)) if errs else float("nan")), len(errs)


def run(name: str, flight: Flight, frames, floor: bool, corner_sigma_px: float = 1.0) -> dict[str, object]:
    truth = {f.stamp_ns: t.t for f, t in zip(frames, flight.world_T_cam_true, strict=True)}
    cfg = EstimatorConfig(floor=floor, dictionary=flight.course.dictionary, corner_sigma_px=corner_sigma_px)
    slam = MarkerSlam(flight.camera, cfg)
    online: dict[int, np.ndarray] = {}
    t0 = time.perf_counter()
    for f, st in zip(frames, flight.states, strict=True):
        est = slam.update(f, st)
        if est is not None:
            online[f.stamp_ns] = est.world_T_cam.t
    t_online = time.perf_counter() - t0
    online_map = slam.current_map()
    t0 = time.perf_counter()
    batch_map, batch_traj = slam.batch_optimize()
    t_batch = time.perf_counter() - t0
    batch = {p.stamp_ns: p.world_T_cam.t for p in batch_traj}
    chain = ChainSlam(flight.camera, ChainConfig(dictionary=flight.course.dictionary))
    chain_traj: dict[int, np.ndarray] = {}
    for f, st in zip(frames, flight.states, strict=True):
        est = chain.update(f, st)
        if est is not None:
            chain_traj[f.stamp_ns] = est.world_T_cam.t
    chain_map = chain.current_map()
    res = {
        "name": name,
        "frames": len(frames),
        "online_frames": len(online),
        "keyframes": slam.keyframe_count,
        "ate_online": ate(online, truth),
        "ate_batch": ate(batch, truth),
        "ate_chain": ate(chain_traj, truth),
        "t_online": t_online,
        "t_batch": t_batch,
    }
    for label, m in (("online", online_map), ("batch", batch_map), ("chain", chain_map)):
        pos, ang = marker_errors(flight.course, m.markers)
        res[f"pos_{label}"] = pos
        res[f"ang_{label}"] = ang
        res[f"map_{label}"] = m
        res[f"scale_{label}"] = map_scale(flight.course, m.markers)
    return res


def report(r: dict[str, object]) -> None:
    print(
        f"\n== {r['name']}: {r['frames']} frames, {r['online_frames']} localised online, {r['keyframes']} keyframes; "
        f"online {r['t_online']:.1f} s, batch {r['t_batch']:.1f} s"
    )
    print(
        f"   ATE world_T_cam (cm): online {100 * r['ate_online']:.2f}   batch {100 * r['ate_batch']:.2f}   "
        f"chain {100 * r['ate_chain']:.2f}   chain/online {r['ate_chain'] / r['ate_online']:.1f}x   "
        f"chain/batch {r['ate_chain'] / r['ate_batch']:.1f}x"
    )
    for label in ("online", "batch", "chain"):
        pos, ang = r[f"pos_{label}"], r[f"ang_{label}"]
        if pos:
            mean_cm, max_cm = 100 * np.mean(list(pos.values())), 100 * max(pos.values())
            mean_deg = math.degrees(np.mean(list(ang.values())))
            scale_pct = 100 * (float(r[f"scale_{label}"]) - 1)
            print(f"   markers {label:6s}: {len(pos):2d} mapped, position error mean {mean_cm:.2f} cm"
                  f" (max {max_cm:.2f}), orientation mean {mean_deg:.2f}°, scale {scale_pct:+.2f} %")


def corridor_figures(r: dict[str, object], course, noise_px: float) -> None:
    ids = [m.marker_id for m in course.markers]
    ours, chain = r["map_batch"], r["map_chain"]
    heights = [abs(ours.marker(i).world_T_marker.t[2]) for i in ids if i in ours.ids]
    print(f"   --floor: max |height| of {len(heights)} markers {100 * max(heights):.2f} cm")

    def horiz(m, i):
        return float(np.linalg.norm(m.marker(i).world_T_marker.t[:2] - course.marker(i).world_T_marker.t[:2]))

    last5 = ids[-5:]
    ours5 = [horiz(ours, i) for i in last5 if i in ours.ids]
    chain5 = [horiz(chain, i) for i in last5 if i in chain.ids]
    if ours5 and chain5:
        print(
            f"   last five markers, horizontal error: ours {100 * np.mean(ours5):.2f} cm, chain "
            f"{100 * np.mean(chain5):.2f} cm, ratio chain/ours {np.mean(chain5) / np.mean(ours5):.1f}x"
        )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    for label, m, style in (("iSAM2 + batch, --floor", ours, "o-"), ("chain (thesis)", chain, "s--")):
        xs = [k for k, i in enumerate(ids) if i in m.ids]
        ax.plot(
            [k + 1 for k in xs],
            [
                100 * np.linalg.norm(m.marker(ids[k]).world_T_marker.t - course.marker(ids[k]).world_T_marker.t)
                for k in xs
            ],
            style,
            label=label,
        )
    ax.set_xlabel("marker along the corridor")
    ax.set_ylabel("position error (cm, log scale)")
    ax.set_yscale("log")
    ax.set_ylim(bottom=0.01)  # marker 1 is the origin (error ~0): keep the axis on the others
    ax.set_title(f"30-marker corridor, extra corner noise {noise_px:g} px: error marker by marker")
    ax.grid(True, alpha=0.3)
    ax.legend()
    out = REPO / "docs" / f"corridor_error_noise{noise_px:g}px.png"
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"   plot: {out}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--noise-px", type=float, default=1.5, help="extra corner noise, px (seeded)")
    ap.add_argument("--only", default="")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--corner-sigma", type=float, default=1.0, help="the estimator's corner noise model, px")
    args = ap.parse_args()
    for name, (course, path) in FLIGHTS.items():
        if args.only and name != args.only:
            continue
        log = record(course, path, args.seed, CACHE / f"{name}-seed{args.seed}.mcap")
        flight = load_flight(name, course, log)
        frames = with_corner_noise(flight, args.noise_px, args.seed) if args.noise_px > 0 else flight.frames
        sd, n = single_frame_scatter(flight, frames)
        print(
            f"\n{name}: single-frame camera-to-marker distance error at 0.8-1.2 m: std {100 * sd:.1f} cm "
            f"over {n} observations (corner noise {args.noise_px} px on top of the render)"
        )
        r = run(name, flight, frames, floor=(name == "corridor30"), corner_sigma_px=args.corner_sigma)
        report(r)
        if name == "corridor30":
            corridor_figures(r, flight.course, args.noise_px)
    return 0


if __name__ == "__main__":
    sys.exit(main())
