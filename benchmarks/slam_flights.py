"""Shared by the SLAM benchmarks: simulated flights with ground truth, and running estimators over them.

A flight is rendered once by ``tellonav sim record`` (cached under ``benchmarks/.cache``), then read
back frame by frame: decoded image, the newest state, and the simulator's truth at the frame's stamp.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.detect import DetectorConfig, MarkerDetector
from slam.types import FrameDetections, MarkerDetection
from tellonav.camera import CameraModel, load_camera
from tellonav.course import Course, load_course
from tellonav.geometry import Transform
from tellonav.log import topics
from tellonav.log.reader import open_log
from tellonav.messages import AccessUnit, GroundTruth, TelloState
from tellonav.tello.video import H264Decoder

REPO = Path(__file__).resolve().parents[1]
CACHE = REPO / "benchmarks" / ".cache"


@dataclass
class Flight:
    name: str
    course: Course
    camera: CameraModel
    frames: list[FrameDetections]  # detections of every frame, in order
    states: list[TelloState | None]  # the newest state before each frame
    world_T_cam_true: list[Transform]  # truth at each frame's stamp


def record(course: str, path: str, seed: int, out: Path, extra: tuple[str, ...] = ()) -> Path:
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        # recorded under a name of its own, then renamed: a second benchmark started meanwhile records its
        # own copy instead of reading this one half written
        tmp = out.with_name(f"{out.stem}.{os.getpid()}.tmp.mcap")
        cmd = ["sim", "record", "--course", course, "--path", path, "--seed", str(seed), "--out", str(tmp), "--quiet"]
        subprocess.run([sys.executable, "-m", "tellonav.cli", *cmd, *extra], check=True, cwd=REPO)
        tmp.replace(out)
    return out


def _nearest_truth(truth: list[GroundTruth], stamps: np.ndarray, stamp_ns: int) -> Transform:
    i = int(np.searchsorted(stamps, stamp_ns))
    i = min(max(i, 0), len(truth) - 1)
    if i > 0 and abs(stamps[i - 1] - stamp_ns) < abs(stamps[i] - stamp_ns):
        i -= 1
    return truth[i].world_T_body


def load_flight(name: str, course_path: str, log_path: Path, detector: DetectorConfig | None = None) -> Flight:
    course = load_course(REPO / course_path)
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    det = MarkerDetector(detector or DetectorConfig(dictionary=course.dictionary, marker_size_m=course.marker_size_m))
    decoder = H264Decoder()
    truth: list[GroundTruth] = []
    images: list[tuple[int, np.ndarray, TelloState | None]] = []
    state: TelloState | None = None
    with open_log(log_path) as log:
        for msg in log.messages([topics.VIDEO, topics.STATE, topics.GROUND_TRUTH]):
            p = msg.payload
            if isinstance(p, TelloState):
                state = p
            elif isinstance(p, GroundTruth):
                truth.append(p)
            elif isinstance(p, AccessUnit):
                for frame in decoder.decode(p):
                    images.append((p.stamp_ns, frame.image, state))
    stamps = np.array([t.stamp_ns for t in truth])
    frames, states, truths = [], [], []
    for stamp, img, st in images:
        frames.append(det.detect(img, camera, stamp))
        states.append(st)
        truths.append(_nearest_truth(truth, stamps, stamp) * camera.body_T_cam)
    return Flight(name, course, camera, frames, states, truths)


def with_corner_noise(flight: Flight, sigma_px: float, seed: int) -> list[FrameDetections]:
    """The flight's detections with seeded Gaussian noise on every corner (candidates recomputed)."""
    from slam.detect import make_detection

    rng = np.random.default_rng(seed)
    out = []
    for f in flight.frames:
        dets = []
        for d in f.detections:
            noisy = d.corners_px + rng.normal(0.0, sigma_px, size=(4, 2))
            dets.append(make_detection(d.marker_id, noisy, d.size_m, flight.camera))
        out.append(FrameDetections(f.stamp_ns, f.image_size, tuple(dets), f.rejected_near_border))
    return out


def _on_course(course: Course, markers) -> list[tuple[int, Transform, Transform]]:
    """(id, estimated ``world_T_marker``, the course's) of each estimated marker the course has."""
    out = []
    for m in markers:
        try:
            out.append((m.marker_id, m.world_T_marker, course.marker(m.marker_id).world_T_marker))
        except KeyError:
            continue
    return out


def marker_errors(course: Course, markers) -> tuple[dict[int, float], dict[int, float]]:
    """Position (m) and orientation (rad) error of each estimated marker against the course."""
    pairs = _on_course(course, markers)
    pos = {i: float(np.linalg.norm(est.t - true.t)) for i, est, true in pairs}
    ang = {i: float(est.angle_to(true)) for i, est, true in pairs}
    return pos, ang


def map_scale(course: Course, markers) -> float:
    """How large the estimated map is against the course: 1.005 is 0.5 % too large (the inverse of the
    scale of the similarity, Umeyama's, that best fits the estimate onto the course). NaN with fewer
    than three markers of the course."""
    from tellonav.tools.evaluation import umeyama

    pairs = _on_course(course, markers)
    if len(pairs) < 3:
        return math.nan
    est = np.array([e.t for _, e, _ in pairs], dtype=np.float64)
    ref = np.array([t.t for _, _, t in pairs], dtype=np.float64)
    return 1.0 / float(umeyama(est, ref, True)[2])


def detection_only(d: MarkerDetection) -> MarkerDetection:
    return d
