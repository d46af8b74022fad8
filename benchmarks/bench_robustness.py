"""Robustness matrix (issue 11): the SLAM on footage from a renderer it was never tuned on.

    .venv/bin/python benchmarks/bench_robustness.py [--kinds floor_loop,walls] [--seeds 3] \\
        [--variants mild-h264,strong-png] [--max-duration 20] [--jobs 2] [--json out.json] \\
        [--cache DIR] [--floor] [--bridge-gaps S]
    .venv/bin/python benchmarks/bench_robustness.py --table out.json [--against before.json]

Scenes, paths and cameras come from ``benchmarks/robust`` (its own renderer: OpenCV's marker images,
a full OpenCV lens, supersampled, optical and motion blur, gamma, shot and read noise, H.264 / MPEG-4 /
lossless). For each kind x variant cell and each seed the frames are detected (``slam.detect``) and run
* online, through ``SlamPipeline`` as the live service does (the map it gives out, the poses it gives);
* batch, ``SlamPipeline.batch_optimize`` as ``tellonav map build`` does;
and two diagnostics that tell per-frame localisation noise from map-shape error:
* ``truemap``: every frame localised against the TRUE map (``prior_map``, no mapping): the ATE the
  corners allow with a perfect map;
* ``truepose``: every marker's pose fitted to its corners from the TRUE camera poses: the map error the
  corners allow with a perfect trajectory;
* the dead-reckoning limit (``dead_reckoning_limit``): across each gap with no marker in view, the
  state's velocity integrated in the TRUE attitude: the error it leaves the markers first seen after
  the gaps, which no estimator can take out without a loop (or, in height, ``--floor`` or ``--tof``).
Corner errors against the true projection (mean inward bias, RMS) and the estimator's own corner sigma
are printed beside them. ATE: RMSE of ``world_T_cam`` positions, in the origin marker's world, no
alignment; map: mean marker position error. Median over seeds, and the worst seed. Beside them the
share of the frames with a marker in view that got an online pose ("localised", what the ATE is over)
and of the markers detected that the batch map holds ("mapped").
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_slam_accuracy import ate
from robust.render import Codec, Lens, RayMap, Sensor, Storage, expose, ray_map, render_linear, true_corners_px
from robust.scenes import FPS, KINDS, Flight, lens_variant, make_flight, states

from slam.config import EstimatorConfig
from slam.detect import DetectorConfig, MarkerDetector
from slam.estimator import MarkerSlam
from slam.inputs import InputFrame
from slam.pipeline import SlamPipeline
from slam.types import FrameDetections, MapEstimate, MarkerEstimate
from tellonav.camera import CameraModel
from tellonav.geometry import Transform
from tellonav.messages import TelloState

TARGETS_CM = {"batch_ate": 2.0, "batch_map": 1.0, "online_ate": 3.0, "online_map": 2.0}


@dataclass(frozen=True)
class Variant:
    name: str
    lens: str
    sensor: Sensor
    storage: Storage


VARIANTS = {
    v.name: v
    for v in (
        Variant("mild-h264", "mild", Sensor(), Storage("h264", 2_000_000)),
        Variant("strong-h264", "strong", Sensor(), Storage("h264", 2_000_000)),
        Variant("strong-png", "strong", Sensor(), Storage("lossless")),
        Variant("strong-mpeg4", "strong", Sensor(), Storage("mpeg4", 2_000_000)),
        Variant(
            "wide-h264-1M-mblur",
            "wide",
            Sensor(supersample=2, sub_frames=3, exposure_s=0.02, psf_sigma_px=0.9, gain=0.8, read_noise_e=10.0),
            Storage("h264", 1_000_000),
        ),
    )
}


def camera_model(lens: Lens, body_T_cam: np.ndarray) -> CameraModel:
    return CameraModel(
        lens.fx,
        lens.fy,
        lens.cx,
        lens.cy,
        lens.dist,
        lens.width,
        lens.height,
        "robust",
        Transform.from_matrix(body_T_cam),
    )


def tello_state(s) -> TelloState:
    return TelloState(
        s.stamp_ns,
        "1.3",
        s.roll_rad,
        s.pitch_rad,
        s.yaw_rad,
        s.velocity_body_mps,
        (0.0, 0.0, 9.81),
        s.tof_m,
        0.5,
        0.0,
        1.0,
        0.0,
        20.0,
        23.0,
    )


@dataclass
class Rendered:
    """One variant of one flight as detected: detections per frame, and each detection's corner errors."""

    frames: list[FrameDetections]
    corner_err: list[np.ndarray]  # per detection, (4, 2) detected - true, px
    inward: list[float]  # per corner, px (positive: inside the true outline)


def render_flight(
    flight: Flight, variants: list[Variant], rays: dict[tuple[str, int], RayMap], baseline: bool = False
) -> dict[str, Rendered]:
    """Every variant's frames, detected; with ``baseline`` also detected without the border-width bias
    correction (``EdgeRefineConfig.ring_bias``), as ``<variant>/noring``, on the same pictures."""
    from robust.scenes import body_T_cam

    bTc = body_T_cam(flight.tilt_down_deg)
    n = int(flight.duration_s * FPS)
    stamps = np.arange(n) / FPS
    out: dict[str, Rendered] = {}
    codecs = {v.name: Codec(v.storage) for v in variants}
    dets: dict[str, list[tuple[str, MarkerDetector, CameraModel]]] = {}
    true_cams: list[np.ndarray] = []
    cfg = DetectorConfig(
        dictionary=flight.dictionary, marker_size_m=0.1, sizes_m={m.marker_id: m.size_m for m in flight.scene.markers}
    )
    for v in variants:
        cam = camera_model(lens_variant(v.lens), bTc)
        dets[v.name] = [(v.name, MarkerDetector(cfg), cam)]
        if baseline:
            plain = MarkerDetector(cfg)
            plain._edge = replace(plain._edge, ring_bias=False)
            dets[v.name].append((v.name + "/noring", plain, cam))
        for name, _, _ in dets[v.name]:
            out[name] = Rendered([], [], [])
    for k, t in enumerate(stamps):
        T_center = flight.body_poses(np.array([t]))[0] @ bTc
        true_cams.append(T_center)
        linear: dict[tuple[str, int, int], np.ndarray] = {}
        for v in variants:
            key = (v.lens, v.sensor.supersample, v.sensor.sub_frames)
            if key not in linear:
                sub = (
                    [0.0]
                    if v.sensor.sub_frames == 1
                    else np.linspace(-0.5, 0.5, v.sensor.sub_frames) * v.sensor.exposure_s
                )
                poses = [T @ bTc for T in flight.body_poses(t + np.asarray(sub))]
                linear[key] = render_linear(flight.scene, rays[(v.lens, v.sensor.supersample)], poses)
            rng = np.random.default_rng([flight.seed, k, zlib.crc32(v.name.encode())])
            img = expose(linear[key], v.sensor, rng)
            for dec in codecs[v.name].push(img):
                for name, det, cam in dets[v.name]:
                    _detect(out[name], (det, cam), dec, flight, true_cams)
    for v in variants:
        for dec in codecs[v.name].flush():
            for name, det, cam in dets[v.name]:
                _detect(out[name], (det, cam), dec, flight, true_cams)
    return out


def _detect(r: Rendered, det_cam, img: np.ndarray, flight: Flight, true_cams: list[np.ndarray]) -> None:
    det, cam = det_cam
    k = len(r.frames)
    f = det.detect(img, cam, round(k * 1e9 / FPS))
    r.frames.append(f)
    lens = Lens(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, tuple(cam.dist))
    by_id = {m.marker_id: m for m in flight.scene.markers}
    for d in f.detections:
        tc = true_corners_px(lens, true_cams[k], by_id[d.marker_id])
        if tc is None:
            continue
        e = d.corners_px - tc
        r.corner_err.append(e)
        c = tc.mean(axis=0)
        toward = (c - tc) / np.linalg.norm(c - tc, axis=1, keepdims=True)
        r.inward.extend(np.sum(e * toward, axis=1).tolist())


def world_of_estimate(flight: Flight, origin_id: int = 1) -> np.ndarray:
    """``estworld_T_room``: the estimator's world is the origin marker's frame (floor), turned 90 deg about
    its x for a wall origin (``--origin-mount wall``: world z the marker's up); while the origin is not
    mapped, the marker that anchored it (``origin_id``) stands in, with the same mount."""
    m1 = next(m for m in flight.scene.markers if m.marker_id == origin_id).world_T_marker
    if flight.origin_mount == "wall":
        turn = np.eye(4)
        turn[:3, :3] = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
        return turn @ np.linalg.inv(m1)
    return np.linalg.inv(m1)


def map_error(est: MapEstimate, true_T: dict[int, np.ndarray]) -> float:
    errs = [
        np.linalg.norm(m.world_T_marker.t - true_T[m.marker_id][:3, 3]) for m in est.markers if m.marker_id in true_T
    ]
    return float(np.mean(errs)) if errs else float("nan")


def true_map(flight: Flight, W: np.ndarray, dictionary: str) -> MapEstimate:
    ms = tuple(
        MarkerEstimate(m.marker_id, m.size_m, Transform.from_matrix(W @ m.world_T_marker), np.eye(6) * 1e-12)
        for m in flight.scene.markers
    )
    return MapEstimate(1, dictionary, ms)


def map_from_true_poses(
    frames: list[FrameDetections], cams: list[np.ndarray], cam: CameraModel
) -> dict[int, np.ndarray]:
    """Each marker's pose (4x4, in the frame of ``cams``) fitted to its corners in every frame, the camera
    poses held at the truth: the map the corners alone allow."""
    from scipy.optimize import least_squares

    obs: dict[int, list[tuple[np.ndarray, np.ndarray, float]]] = {}
    for f, T in zip(frames, cams, strict=True):
        for d in f.detections:
            obs.setdefault(d.marker_id, []).append((T, d.corners_px, d.size_m))
    out = {}
    for mid, lst in obs.items():
        if len(lst) < 3:
            continue
        T0, c0, size = lst[len(lst) // 2]
        h = size / 2
        corners = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        _, rv, tv = cv2.solvePnP(corners, c0.reshape(4, 1, 2), cam.K, cam.D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        M0 = Transform.from_rvec_tvec(rv, tv)
        start = Transform.from_matrix(T0) * M0
        x0 = np.concatenate([start.rvec(), start.t])
        inv = [np.linalg.inv(T) for T, _, _ in lst]
        target = np.concatenate([c.reshape(-1) for _, c, _ in lst])

        def resid(x, inv=inv, target=target, corners=corners):
            M = np.eye(4)
            M[:3, :3] = cv2.Rodrigues(x[:3])[0]
            M[:3, 3] = x[3:]
            pts = []
            for Ti in inv:
                C = Ti @ M
                px, _ = cv2.projectPoints(corners, cv2.Rodrigues(C[:3, :3])[0], C[:3, 3], cam.K, cam.D)
                pts.append(px.reshape(-1))
            return np.concatenate(pts) - target

        sol = least_squares(resid, x0, loss="huber", f_scale=2.0)
        M = np.eye(4)
        M[:3, :3] = cv2.Rodrigues(sol.x[:3])[0]
        M[:3, 3] = sol.x[3:]
        out[mid] = M
    return out


def dead_reckoning_limit(
    flight: Flight, frames: list[FrameDetections], tstates: list[TelloState], gap_ns: int
) -> tuple[float, int, float]:
    """What the Tello's velocity alone allows the markers first seen after a gap: the frames are cut into
    segments by gaps (no marker in view for longer than ``gap_ns``, the estimator's ``recent_ns``); each gap
    is dead-reckoned as ``coast`` does, integrating the state's velocity at the frame rate, but in the
    TRUE attitude. The errors (room frame, m) add up from segment to segment; a segment that sees a
    marker seen before starts again from zero (the map places it). Returns the mean over the markers of
    the error their first segment starts with, the number of gaps, and the median gap's error. Without a
    loop, no estimator places those markers better from these readings; in height, ``--floor`` and
    ``--tof`` can."""
    stamps = np.array([f.stamp_ns for f in frames], dtype=np.int64)
    if not len(frames):
        return math.nan, 0, math.nan
    poses = flight.body_poses(stamps * 1e-9)
    st_ns = np.array([s.stamp_ns for s in tstates], dtype=np.int64)
    seen = [{d.marker_id for d in f.detections} for f in frames]
    known: set[int] = set()
    first_err: dict[int, float] = {}
    cum = np.zeros(3)
    gap_errs: list[float] = []
    last = None  # index of the last frame with a marker in view
    for i, ids in enumerate(seen):
        if not ids:
            continue
        if last is not None and stamps[i] - stamps[last] > gap_ns:
            travel = np.zeros(3)
            for k in range(last + 1, i + 1):  # the state each frame comes with, in that frame's attitude
                j = int(np.searchsorted(st_ns, stamps[k], side="right")) - 1
                if j >= 0:
                    v = np.asarray(tstates[j].velocity_mps, dtype=np.float64)
                    travel += poses[k][:3, :3] @ v * ((stamps[k] - stamps[k - 1]) * 1e-9)
            err = travel - (poses[i][:3, 3] - poses[last][:3, 3])
            gap_errs.append(float(np.linalg.norm(err)))
            # a segment that sees a mapped marker again is placed by it; otherwise it inherits the error
            cum = np.zeros(3) if ids & known else cum + err
        for m in ids - known:
            first_err[m] = float(np.linalg.norm(cum))
        known |= ids
        last = i
    mean = float(np.mean(list(first_err.values()))) if first_err else math.nan
    return mean, len(gap_errs), float(np.median(gap_errs)) if gap_errs else math.nan


def run_cell(
    flight: Flight, variant: Variant, r: Rendered, tstates: list[TelloState], settings: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One cell of one seed. ``settings``: EstimatorConfig fields for the online and batch runs
    (``--floor``, ``--bridge-gaps``); the true-map and true-pose diagnostics do not depend on them."""
    from robust.scenes import body_T_cam

    cam = camera_model(lens_variant(variant.lens), body_T_cam(flight.tilt_down_deg))
    stamps = np.arange(len(r.frames)) / FPS
    det_cfg = DetectorConfig(dictionary=flight.dictionary)
    res: dict[str, Any] = {}
    at_origin: dict[int, bool] = {}  # per online pose: given in the origin's world (else the anchor's)

    def feed(pipe: SlamPipeline) -> dict[int, np.ndarray]:
        online: dict[int, np.ndarray] = {}
        si = 0
        for f in r.frames:
            while si < len(tstates) and tstates[si].stamp_ns <= f.stamp_ns:
                pipe.step(InputFrame(tstates[si].stamp_ns, state=tstates[si]))
                si += 1
            step = pipe.step(InputFrame(f.stamp_ns, detections=f))
            if step is not None and step.estimate is not None:
                online[f.stamp_ns] = step.estimate.world_T_cam.t
                est = pipe.estimator
                at_origin[f.stamp_ns] = isinstance(est, MarkerSlam) and est.anchored_at_origin()
        return online

    est_cfg = EstimatorConfig(dictionary=flight.dictionary, origin_mount=flight.origin_mount, **(settings or {}))
    t0 = time.perf_counter()
    pipe = SlamPipeline(cam, det_cfg, est_cfg, maps=True)
    online = feed(pipe)
    # the world the estimator ends in: the origin's, or (origin never mapped) its anchor's; online
    # poses given in the other world (before the origin was mapped) are left out of the online ATE
    final_at_origin = pipe.current_map().anchored_at_origin
    anchor = getattr(pipe.estimator, "anchor_id", None)
    W = world_of_estimate(flight, 1 if final_at_origin or anchor is None else int(anchor))
    res["origin_mapped"] = float(final_at_origin)
    online = {k: v for k, v in online.items() if at_origin.get(k) == final_at_origin}
    truth_cams = [W @ T @ body_T_cam(flight.tilt_down_deg) for T in flight.body_poses(stamps)]
    truth = {f.stamp_ns: T[:3, 3] for f, T in zip(r.frames, truth_cams, strict=True)}
    true_T = {m.marker_id: W @ m.world_T_marker for m in flight.scene.markers}
    res["online_ate"] = ate(online, truth)
    res["online_map"] = map_error(pipe.current_map(), true_T)
    res["localised"] = len(online) / max(1, sum(1 for f in r.frames if f.detections))
    res["corner_sigma_est"] = float(pipe.estimator.corner_sigma_px or math.nan)
    res["failures"] = len(pipe.failures)
    res["mapped_online"] = len(pipe.current_map().markers)
    held: dict[str, int] = {}
    for (_, reason), n in pipe.estimator.rejections.items():
        held[reason] = held.get(reason, 0) + n
    res["rejections"] = held  # frames per reason, over all markers
    try:
        bmap, btraj = pipe.batch_optimize(frame_covariances=False)
        res["batch_ate"] = ate({p.stamp_ns: p.world_T_cam.t for p in btraj}, truth)
        res["batch_map"] = map_error(bmap, true_T)
        res["mapped"] = len(bmap.markers) / len({d.marker_id for f in r.frames for d in f.detections} or {0})
    except Exception as e:  # a failed batch is a result, not a crash of the matrix
        print(f"   batch failed: {type(e).__name__}: {e}", file=sys.stderr)
        res["batch_ate"] = res["batch_map"] = math.nan
    # (a) per-frame localisation against the true map
    tm = SlamPipeline(
        cam,
        det_cfg,
        EstimatorConfig(
            dictionary=flight.dictionary, prior_map=true_map(flight, W, flight.dictionary), keep_mapping=False
        ),
        maps=False,
    )
    res["truemap_ate"] = ate(feed(tm), truth)
    # (b) the map from the true poses
    tp = map_from_true_poses(r.frames, truth_cams, cam)
    errs = [np.linalg.norm(tp[i][:3, 3] - true_T[i][:3, 3]) for i in tp if i in true_T]
    res["truepose_map"] = float(np.mean(errs)) if errs else math.nan
    err = np.array(r.corner_err).reshape(-1, 2) if r.corner_err else np.zeros((0, 2))
    res["corner_rms_px"] = float(np.sqrt(np.mean(np.sum(err * err, axis=1)))) if len(err) else math.nan
    res["corner_inward_px"] = float(np.mean(r.inward)) if r.inward else math.nan
    res["dr_map"], res["gaps"], res["dr_gap"] = dead_reckoning_limit(flight, r.frames, tstates, est_cfg.recent_ns)
    res["t_slam_s"] = time.perf_counter() - t0
    return res


_RAYS: dict[tuple[str, int], RayMap] = {}


def _cache_file(cache: Path, kind: str, seed: int, max_dur: float, name: str) -> Path:
    return cache / f"{kind}-{seed}-{max_dur:g}s-{name.replace('/', '+')}.pkl"


def rendered_flight(
    flight: Flight, names: list[str], max_dur: float, baseline: bool, cache: Path | None
) -> tuple[dict[str, Rendered], float]:
    """Every variant's detections of ``flight``: from ``cache`` (one pickle per variant, written by an
    earlier run of the same detector) where it has them, else rendered and detected (and stored there).
    Only detections are kept: re-running the estimator over many seeds then takes seconds, not the
    minutes a flight's rendering takes. A changed detector needs a fresh cache directory."""
    wanted = names + ([n + "/noring" for n in names] if baseline else [])
    out: dict[str, Rendered] = {}
    if cache is not None:
        for n in wanted:
            f = _cache_file(cache, flight.kind, flight.seed, max_dur, n)
            if f.exists():
                out[n] = pickle.loads(f.read_bytes())
    todo = [n for n in names if n not in out or (baseline and n + "/noring" not in out)]
    t0 = time.perf_counter()
    if todo:
        variants = [VARIANTS[n] for n in todo]
        for v in variants:
            key = (v.lens, v.sensor.supersample)
            if key not in _RAYS:
                _RAYS[key] = ray_map(lens_variant(v.lens), v.sensor.supersample)
        fresh = render_flight(flight, variants, _RAYS, baseline)
        if cache is not None:
            cache.mkdir(parents=True, exist_ok=True)
            for n, r in fresh.items():
                f = _cache_file(cache, flight.kind, flight.seed, max_dur, n)
                tmp = f.with_suffix(".tmp")
                tmp.write_bytes(pickle.dumps(r))
                tmp.replace(f)  # whole or not at all: a run cut short leaves no half file
        out.update(fresh)
    return {n: out[n] for n in wanted}, time.perf_counter() - t0


def run_flight(
    job: tuple[str, int, list[str], float, bool, Path | None, dict[str, Any], str],
) -> list[dict[str, Any]]:
    kind, seed, names, max_dur, baseline, cache, settings, suffix = job
    flight = make_flight(kind, seed, max_dur)
    rendered, t_render = rendered_flight(flight, names, max_dur, baseline, cache)
    tstates = [tello_state(s) for s in states(flight, np.random.default_rng([seed, 7]))]
    rows = []
    for name, r in rendered.items():
        v = VARIANTS[name.split("/")[0]]
        res = run_cell(flight, v, r, tstates, settings)
        name += suffix
        row = {
            "kind": kind,
            "seed": seed,
            "variant": name,
            "frames": len(r.frames),
            "speed": flight.path.speed,
            "height": flight.path.height,
            "t_render_s": t_render,
            **res,
        }
        print(
            f"{kind:10s} seed {seed} {name:20s} {row['frames']:4d} fr "
            f"{flight.path.speed:.2f} m/s h {flight.path.height:.2f}: "
            + " ".join(
                f"{k} {100 * row[k]:.2f}"
                for k in ("online_ate", "online_map", "batch_ate", "batch_map", "truemap_ate", "truepose_map")
            )
            + f" cm; {row['gaps']} gaps, dead-reckoning limit {100 * row['dr_map']:.2f} cm"
            + f"; corners rms {row['corner_rms_px']:.3f} inward {row['corner_inward_px']:+.3f} px, sigma est "
            f"{row['corner_sigma_est']:.2f}; render {t_render:.0f} s slam {row['t_slam_s']:.0f} s",
            flush=True,
        )
        rows.append(row)
    return rows


COLS = ("online_ate", "online_map", "batch_ate", "batch_map", "truemap_ate", "truepose_map")


def _cells(rows: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """The (kind, variant) cells of ``rows``, in the order of KINDS and VARIANTS."""
    return sorted(
        {(str(r["kind"]), str(r["variant"])) for r in rows},
        key=lambda c: (KINDS.index(c[0]), list(VARIANTS).index(c[1].split("/")[0]), c[1]),
    )


def _rows_of(rows: list[dict[str, Any]], kind: str, variant: str) -> list[dict[str, Any]]:
    """The seeds of one cell."""
    return [r for r in rows if r["kind"] == kind and r["variant"] == variant]


def _median_worst_cm(rs: list[dict[str, Any]], key: str) -> tuple[float, float]:
    """The median and the worst over the seeds ``rs`` of a figure in metres, in cm (NaN without seeds)."""
    if not rs:
        return math.nan, math.nan
    vals = 100 * np.array([float(r[key]) for r in rs])
    return float(np.nanmedian(vals)), float(np.nanmax(vals))


def _median_share(rs: list[dict[str, Any]], key: str) -> float:
    """The median over the seeds ``rs`` of a share (NaN where none has it)."""
    return float(np.nanmedian([float(r.get(key, math.nan)) for r in rs])) if rs else math.nan


def table(rows: list[dict[str, Any]]) -> tuple[list[str], tuple[str, str, str, float]]:
    """Markdown lines (median over seeds / worst seed, cm; corner figures in px) and the worst cell."""
    lines = [
        "| kind | variant | seeds | online ATE | online map | batch ATE | batch map | true-map ATE | true-pose map "
        "| corner RMS / inward px | sigma est px | localised | mapped |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    worst = ("", "", "", -1.0)
    cells = _cells(rows)
    for kind, var in cells:
        rs = _rows_of(rows, kind, var)
        parts = []
        for c in COLS:
            med, mx = _median_worst_cm(rs, c)
            parts.append(f"{med:.2f} / {mx:.2f}")
            if c in TARGETS_CM:
                over = med / TARGETS_CM[c]
                if over > worst[3]:
                    worst = (kind, var, c, over)
        cr = np.nanmedian([float(r["corner_rms_px"]) for r in rs])
        ci = np.nanmedian([float(r["corner_inward_px"]) for r in rs])
        se = np.nanmedian([float(r["corner_sigma_est"]) for r in rs])
        mapped = _median_share(rs, "mapped")  # of the markers detected
        localised = _median_share(rs, "localised")  # of the frames with one
        lines.append(
            f"| {kind} | {var} | {len(rs)} | "
            + " | ".join(parts)
            + f" | {cr:.3f} / {ci:+.3f} | {se:.2f} | {localised:.0%} | {mapped:.0%} |"
        )
    return lines, worst


def _limit(rs: list[dict[str, Any]]) -> str:
    """A cell's median number of gaps and median dead-reckoning map limit (cm), "–" where its rows have
    none (a --json file written before the figure existed)."""
    if not rs or any("dr_map" not in r for r in rs):
        return "–"
    gaps = float(np.median([r["gaps"] for r in rs]))
    return f"{gaps:g}, {_median_worst_cm(rs, 'dr_map')[0]:.2f}"


def comparison(before: list[dict[str, Any]], after: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: each cell of ``after`` beside the same cell of ``before`` (median / worst seed,
    cm; the shares of frames localised and of markers mapped as medians), and how many cells meet all
    four targets."""
    lines = [
        "| kind | variant | seeds | localised | mapped | batch ATE | batch map | online ATE | online map "
        "| true-map ATE | true-pose map | gaps, dead-reckoning limit |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def cm(rs: list[dict[str, Any]], key: str) -> str:
        med, worst = _median_worst_cm(rs, key)
        return f"{med:.2f} / {worst:.2f}"

    cells = _cells(after)
    met = 0
    for kind, var in cells:
        r_after, r_before = _rows_of(after, kind, var), _rows_of(before, kind, var)
        shares = [
            f"{_median_share(r_before, k):.0%} → {_median_share(r_after, k):.0%}" for k in ("localised", "mapped")
        ]
        batch = []
        for k in ("batch_ate", "batch_map"):
            med, worst = _median_worst_cm(r_after, k)
            batch.append(f"{cm(r_before, k)} → **{med:.2f}** / {worst:.2f}")
        met += all(_median_worst_cm(r_after, k)[0] <= t for k, t in TARGETS_CM.items())
        lines.append(
            f"| {kind} | {var} | {len(r_before)} → {len(r_after)} | {shares[0]} | {shares[1]} | "
            f"{batch[0]} | {batch[1]} | {cm(r_after, 'online_ate')} | {cm(r_after, 'online_map')} | "
            f"{cm(r_after, 'truemap_ate')} | {cm(r_after, 'truepose_map')} | {_limit(r_after)} |"
        )
    lines.append(f"\ncells whose medians meet all four targets: {met} of {len(cells)}")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per kind")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--max-duration", type=float, default=20.0, help="seconds of flight at most")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--baseline", action="store_true", help="also each variant without the border-width correction")
    ap.add_argument("--table", type=Path, default=None, help="only print the table of a --json file")
    ap.add_argument("--against", type=Path, default=None, help="with --table: beside this earlier --json file's cells")
    ap.add_argument(
        "--cache", type=Path, default=None, help="keep each flight's detections here and reuse them (same detector)"
    )
    ap.add_argument("--floor", action="store_true", help="the estimator's --floor (rows named <variant>/floor)")
    ap.add_argument("--tof", action="store_true", help="the estimator's --tof: the ToF height (rows <variant>/tof)")
    ap.add_argument(
        "--bridge-gaps",
        type=float,
        default=None,
        metavar="S",
        help="the estimator's --bridge-gaps (rows <variant>/bridgeS)",
    )
    args = ap.parse_args()
    if args.table and args.against:
        print("\n".join(comparison(json.loads(args.against.read_text()), json.loads(args.table.read_text()))))
        return 0
    if args.table:
        lines, worst = table(json.loads(args.table.read_text()))
        print("\n".join(lines))
        print(f"\nworst cell (median against its target): {worst[0]} / {worst[1]}: {worst[2]} at {worst[3]:.2f}x")
        return 0
    names = [n for n in args.variants.split(",") if n]
    kinds = [k for k in args.kinds.split(",") if k]
    for option, given, known in (("--variants", names, list(VARIANTS)), ("--kinds", kinds, list(KINDS))):
        if unknown := [n for n in given if n not in known]:
            ap.error(f"{option}: unknown {', '.join(unknown)} (known: {', '.join(known)})")
    settings: dict[str, Any] = {}
    suffix = ""
    if args.floor:
        settings["floor"] = True
        suffix += "/floor"
    if args.tof:
        settings["use_tof"] = True
        suffix += "/tof"
    if args.bridge_gaps is not None:
        settings["coast_max_ns"] = round(args.bridge_gaps * 1e9)
        suffix += f"/bridge{args.bridge_gaps:g}"
    jobs = [  # every kind's first seed first: a run cut short still covers every kind
        (k, s, names, args.max_duration, args.baseline, args.cache, settings, suffix)
        for s in range(args.first_seed, args.first_seed + args.seeds)
        for k in kinds
    ]
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            for rs in ex.map(run_flight, jobs):
                rows += rs
                if args.json:  # as they come: a run cut short keeps what it measured
                    args.json.write_text(json.dumps(rows, indent=1))
    else:
        for j in jobs:
            rows += run_flight(j)
            if args.json:
                args.json.write_text(json.dumps(rows, indent=1))
    lines, worst = table(rows)
    print("\nmedian / worst seed; ATE and map in cm\n")
    print("\n".join(lines))
    print(
        f"\nworst cell (median against its target): {worst[0]} / {worst[1]}: {worst[2]} at {worst[3]:.2f}x the target"
    )
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
