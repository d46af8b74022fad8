"""Shared by the flight tests: the three processes of a flight, and judging it from the simulator's truth."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from conftest import REPO

from control.config import load_control_config
from control.coursecheck import aligned_world_T_body, truth_alignments
from control.targets import load_target_table
from slam.detect import DetectorConfig
from slam.estimator import EstimatorConfig
from slam.pipeline import SlamPipeline
from tellonav.camera import CameraModel, load_camera
from tellonav.course import Course, load_course
from tellonav.geometry import Transform
from tellonav.procs import Child

CAM = load_camera(REPO / "config/cameras/tello.yaml")
CONFIG = load_control_config(REPO / "config/control/thesis.yaml")
TABLE = load_target_table(REPO / "config/targets/thesis.yaml")


def lockstep_pipeline(course: Course, cam: CameraModel) -> SlamPipeline:
    """The SLAM pipeline a lock-step flight of ``course`` runs: its dictionary, size and origin, --floor."""
    return SlamPipeline(
        cam,
        DetectorConfig(dictionary=course.dictionary, marker_size_m=course.marker_size_m),
        EstimatorConfig(origin_id=course.origin_id, dictionary=course.dictionary, floor=True),
    )


def read_truth(path: Path) -> tuple[np.ndarray, list[Transform]]:
    """(monotonic ns, world_T_body) of every truth row with a monotonic stamp."""
    import csv

    stamps, poses = [], []
    with path.open() as f:
        for row in csv.DictReader(f):
            if row["mono_ns"]:
                stamps.append(int(row["mono_ns"]))
                q = [float(row[k]) for k in ("qx", "qy", "qz", "qw")]
                poses.append(Transform.from_quat_xyzw(q, [float(row[k]) for k in ("x_m", "y_m", "z_m")]))
    return np.array(stamps, dtype=np.int64), poses


def course_order_from_truth(course: Course, stamps: np.ndarray, poses: list[Transform]) -> list[int]:
    a = CONFIG.aligned
    table = TABLE.with_course(course)
    got = truth_alignments(
        poses, [int(t) for t in stamps], course, table, CAM.body_T_cam, (a.x_m, a.y_m, a.z_m, a.yaw_rad)
    )
    return [i for _, i in got]


def landed_at_end(course: Course, poses: list[Transform], tolerance_m: float = 0.25) -> bool:
    """The last truth is on the floor where aligning to the end marker puts the drone."""
    end = course.marker(course.end_id if course.end_id is not None else course.ids[-1])
    target = TABLE.with_course(course).target_for(end.marker_id)
    assert target is not None
    spot = aligned_world_T_body(end.world_T_marker, target, CAM.body_T_cam)
    last = poses[-1].t
    return bool(last[2] - course.room.floor_z_m < 0.02 and np.linalg.norm(last[:2] - spot.t[:2]) < tolerance_m)


def speed_mps(stamps: np.ndarray, poses: list[Transform], t0_ns: int, t1_ns: int) -> float:
    """The largest horizontal speed between t0 and t1 (truth at 20 Hz, over 0.25 s steps)."""
    idx = np.flatnonzero((stamps >= t0_ns) & (stamps <= t1_ns))
    p = np.array([poses[i].t for i in idx])
    t = stamps[idx] / 1e9
    if len(idx) < 6:
        return float("nan")
    return float(max(np.linalg.norm(p[k + 5, :2] - p[k, :2]) / (t[k + 5] - t[k]) for k in range(len(idx) - 5)))


def first_time_on_floor(course: Course, stamps: np.ndarray, poses: list[Transform], after_ns: int) -> int | None:
    for t, T in zip(stamps, poses, strict=True):
        if t >= after_ns and T.t[2] - course.room.floor_z_m < 0.005:
            return int(t)
    return None


class Processes:
    """sim + slam + control for one drone, started as processes; stopped in reverse order."""

    def __init__(
        self,
        tmp: Path,
        course: str,
        address: str,
        zenoh_port: int,
        name: str = "t",
        sim_args: tuple[str, ...] = (),
        control_args: tuple[str, ...] = (),
    ) -> None:
        self.course_path = str(REPO / "config/courses" / f"{course}.yaml")
        self.course = load_course(self.course_path)
        self.truth = tmp / "truth.csv"
        self.control_log = tmp / "control.mcap"
        endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        self.sim = Child(
            "sim",
            ["sim", "--course", self.course_path, "--address", address, "--truth-csv", str(self.truth), *sim_args],
        )
        self.sim.wait_for("serving", 60)
        self.slam = Child(
            "slam",
            [
                "slam",
                "--drone",
                address,
                "--name",
                name,
                "--floor",
                "--listen",
                endpoint,
                "--log",
                str(tmp / "slam.mcap"),
            ],
        )
        self.control = Child(
            "control",
            [
                "control",
                "--drone",
                address,
                "--name",
                name,
                "--course",
                self.course_path,
                "--connect",
                endpoint,
                "--log",
                str(self.control_log),
                *control_args,
            ],
        )

    def truth_now(self) -> tuple[np.ndarray, list[Transform]]:
        return read_truth(self.truth)

    def close(self) -> None:
        for child in (self.control, self.slam, self.sim):
            if child.running():
                child.stop(20)


def wait_until(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.1)
