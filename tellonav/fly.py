"""``tellonav fly``: a whole flight as three processes: the simulator, the SLAM service, the controller.

    tellonav fly --course config/courses/thesis1.yaml              # simulated Tello on 127.0.0.1
    tellonav fly --course FILE --drone 192.168.10.1                # a real Tello (no simulator)
    tellonav fly --course FILE --address 127.0.0.2 --name a --connect tcp/127.0.0.1:7447   # via a router

Starts ``tellonav sim`` (unless ``--drone``), then ``tellonav slam`` and ``tellonav control`` on one
zenoh network (the service listens on 127.0.0.1, or all three connect to ``--connect``'s router), waits
for the controller to land and end the flight, stops the others, and prints the controller's summary,
the SLAM trajectory's error against the simulator's truth (ATE) and where the logs are. Exits with the
controller's code: 0 when the course was completed. Ctrl-C lands the drone first.
"""

from __future__ import annotations

import argparse
import csv
import json
import signal
import time
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tellonav.bus import DEFAULT_ENDPOINT, topic
from tellonav.cliargs import (
    add_camera_argument,
    add_command,
    add_endpoint_arguments,
    add_seed_argument,
    bus_config_from_args,
    default_log_dir,
    finite_float,
    in_range,
    ipv4,
)
from tellonav.errors import ConfigError, TellonavError
from tellonav.live import add_foxglove_arguments, child_foxglove_arguments
from tellonav.procs import Child
from tellonav.sim import limits


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers, "fly", run,
        "fly a course with the simulator, the SLAM service and the controller as three processes",
        "Start the simulated Tello (or use --drone), the SLAM service and the controller, fly the course, land, "
        "and print the controller's summary and the trajectory error against the truth.",
    )  # fmt: skip
    add_fly_arguments(p)


def add_fly_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--course", required=True, metavar="FILE", help="course file (config/courses/...)")
    p.add_argument("--drone", type=ipv4(), metavar="IP",
                   help="fly this drone (a real Tello, or a simulator already running)")
    p.add_argument("--address", type=ipv4(loopback=True), default="127.0.0.1",
                   help="the simulator's loopback address (127.0.0.2... for more)")
    p.add_argument("--name", default="tello1", help="drone name in the zenoh keys")
    add_endpoint_arguments(
        p,
        listen=f"without --connect: where the SLAM service listens (default {DEFAULT_ENDPOINT})",
        connect="a zenoh router every process connects to",
        port_alias="--zenoh-port",
    )
    add_camera_argument(p)
    p.add_argument("--video-latency-s", type=in_range(limits.VIDEO_LATENCY), default=0.0,
                   help=f"the simulator's video latency, {limits.VIDEO_LATENCY} (thesis: 1.5)")
    add_seed_argument(p)
    p.add_argument("--battery", type=in_range(limits.BATTERY), default=87.0,
                   help="the simulator's battery at start, percent")
    p.add_argument("--flight-minutes", type=in_range(limits.FLIGHT_MINUTES), default=10.0,
                   help=f"how long the simulator's battery lasts, {limits.FLIGHT_MINUTES}")
    p.add_argument("--fps", type=in_range(limits.FPS), default=30.0,
                   help=f"the simulator's video frame rate, {limits.FPS}")
    p.add_argument("--no-floor", action="store_true", help="do not tell the SLAM service the markers lie flat")
    p.add_argument("--no-prediction", action="store_true", help="the controller does not predict the pose forward")
    p.add_argument("--log-dir", metavar="DIR", help="where the logs go (default logs/fly-<time>-<name>)")
    p.add_argument("--timeout-s", type=finite_float(0, 86400, "s", lo_open=True), default=600.0,
                   help="land and give up after this long, (0, 86400] s")
    add_foxglove_arguments(p)  # the slam service's view on PORT, the controller's on PORT+1


@dataclass(frozen=True)
class TrajectoryError:
    poses: int
    rmse_m: float
    median_m: float
    max_m: float


def read_truth_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(monotonic ns, positions (N, 3)) of a ``tellonav sim --truth-csv`` file, rows with a monotonic stamp."""
    stamps, pos = [], []
    with path.open() as f:
        for row in csv.DictReader(f):
            if row.get("mono_ns"):
                stamps.append(int(row["mono_ns"]))
                pos.append((float(row["x_m"]), float(row["y_m"]), float(row["z_m"])))
    return np.array(stamps, dtype=np.int64), np.array(pos, dtype=np.float64).reshape(-1, 3)


def slam_positions(log_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(frame receive ns, world_T_body positions (N, 3)) of a SLAM service's flight log, from the first
    map anchored at the origin marker on (before it, the world is whichever marker was seen first)."""
    from tellonav.log.reader import open_log, transform_from_pose

    stamps, pos = [], []
    anchored_ns = None
    with open_log(log_path) as log:
        for m in log.messages(["/slam/map", "/slam/world_T_body"]):
            if m.topic == "/slam/map":
                if anchored_ns is None and m.payload.get("anchored_at_origin"):
                    anchored_ns = m.log_time_ns
            elif anchored_ns is not None and m.log_time_ns >= anchored_ns:
                stamps.append(m.log_time_ns)
                pos.append(transform_from_pose(m.payload.pose).t)
    return np.array(stamps, dtype=np.int64), np.array(pos, dtype=np.float64).reshape(-1, 3)


def trajectory_error(
    est_ns: np.ndarray, est_m: np.ndarray, truth_ns: np.ndarray, truth_m: np.ndarray, latency_ns: int = 0
) -> TrajectoryError | None:
    """Each estimate against the truth at its frame's capture time (receipt minus ``latency_ns``),
    interpolated; no alignment (both are in the origin marker's frame)."""
    if est_ns.size == 0 or truth_ns.size < 2:
        return None
    at = est_ns - latency_ns
    ok = (at >= truth_ns[0]) & (at <= truth_ns[-1])
    if not ok.any():
        return None
    t = truth_ns.astype(np.float64)
    ref = np.stack([np.interp(at[ok].astype(np.float64), t, truth_m[:, i]) for i in range(3)], axis=1)
    e = np.linalg.norm(est_m[ok] - ref, axis=1)
    return TrajectoryError(int(ok.sum()), float(np.sqrt(np.mean(e**2))), float(np.median(e)), float(e.max()))


def _course_is_flat(course_path: str) -> bool:
    from tellonav.course import load_course

    course = load_course(course_path)
    return all(abs(m.world_T_marker.R[2, 2]) > 0.999 for m in course.markers)


def _check_files(args: argparse.Namespace) -> bool:
    """Read the course and camera files (and check the name) here, so a bad one is one clear error
    before any process starts. Returns whether the course's markers all lie flat."""
    from tellonav.camera import load_camera

    try:
        topic(args.name, "pose")
    except ConfigError as e:
        raise ConfigError(f"--name: {e}") from None
    flat = _course_is_flat(args.course)
    load_camera(args.camera)
    return flat


def run(args: argparse.Namespace) -> int:
    floor = _check_files(args) and not args.no_floor
    log_dir = Path(args.log_dir) if args.log_dir else default_log_dir("fly", args.name)
    log_dir.mkdir(parents=True, exist_ok=True)
    drone = args.drone or args.address
    # the SLAM service listens (or connects to a router) and the controller connects to it (or the router)
    bus = bus_config_from_args(args, listen=() if args.connect else (DEFAULT_ENDPOINT,))
    endpoints = [*_each("--listen", bus.listen), *_each("--connect", bus.connect)]
    stop_reason: list[str] = []

    def _on_signal(signum: int, frame: types.FrameType | None) -> None:
        stop_reason.append(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    children: list[Child] = []
    truth_csv = log_dir / "truth.csv"
    sim_args = ["sim", "--course", args.course, "--address", args.address, "--camera", args.camera]
    sim_args += ["--seed", str(args.seed), "--video-latency-s", str(args.video_latency_s), "--fps", str(args.fps)]
    sim_args += ["--battery", str(args.battery), "--flight-minutes", str(args.flight_minutes)]
    sim_args += ["--truth-csv", str(truth_csv)]
    slam_args = ["slam", "--drone", drone, "--name", args.name, "--camera", args.camera]
    slam_args += ["--log", str(log_dir / "slam.mcap"), *endpoints]
    slam_args += ["--floor"] if floor else []
    slam_args += child_foxglove_arguments(args, 0)
    control_args = ["control", "--drone", drone, "--name", args.name, "--course", args.course]
    control_args += ["--camera", args.camera, *_each("--connect", bus.connect or bus.listen)]
    control_args += ["--log", str(log_dir / "control.mcap")]
    control_args += ["--no-prediction"] if args.no_prediction else []
    control_args += child_foxglove_arguments(args, 1)
    try:
        if args.drone is None:
            sim = Child("sim", sim_args, echo=lambda line: print(f"[sim]  {line}", flush=True))
            children.append(sim)
            sim.wait_for("serving", 60.0)
        slam = Child("slam", slam_args, echo=lambda line: print(f"[slam] {line}", flush=True))
        children.append(slam)
        control = Child("control", control_args, echo=lambda line: print(line, flush=True))
        children.append(control)
        rc = _wait_control(control, slam, args.timeout_s, stop_reason)
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for child in reversed(children):
            child.stop()
    _report(args, log_dir, truth_csv, rc)
    return rc


def _each(option: str, values: tuple[str, ...]) -> list[str]:
    """``option`` before each of ``values``: ``--connect A --connect B``."""
    return [word for value in values for word in (option, value)]


def _wait_control(control: Child, slam: Child, timeout_s: float, stop_reason: list[str]) -> int:
    deadline = time.monotonic() + timeout_s
    forwarded = False
    while control.running():
        if (stop_reason or time.monotonic() > deadline) and not forwarded:
            why = stop_reason[0] if stop_reason else f"the {timeout_s:.0f} s timeout"
            print(f"tellonav fly: {why}: the controller lands the drone", flush=True)
            control.signal(signal.SIGTERM)
            forwarded = True
        time.sleep(0.1)
    return control.wait(5.0)


def _report(args: argparse.Namespace, log_dir: Path, truth_csv: Path, rc: int) -> None:
    summary: dict[str, object] = {"course": args.course, "control_exit": rc, "logs": str(log_dir)}
    slam_log = log_dir / "slam.mcap"
    if truth_csv.exists() and slam_log.exists():
        try:
            err = trajectory_error(
                *slam_positions(slam_log), *read_truth_csv(truth_csv), latency_ns=round(args.video_latency_s * 1e9)
            )
        except TellonavError as e:
            print(f"tellonav fly: cannot compare with the truth: {e}", flush=True)
            err = None
        if err is not None:
            print(
                f"tellonav fly: SLAM body position against the simulator's truth over {err.poses} poses "
                "(in the origin marker's frame): "
                f"ATE {100 * err.rmse_m:.1f} cm RMSE, median {100 * err.median_m:.1f} cm, max {100 * err.max_m:.1f} cm",
                flush=True,
            )
            summary["ate"] = {"poses": err.poses, "rmse_m": err.rmse_m, "median_m": err.median_m, "max_m": err.max_m}
    (log_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        f"tellonav fly: logs in {log_dir} (slam.mcap, control.mcap{', truth.csv' if truth_csv.exists() else ''})",
        flush=True,
    )


__all__ = ["DEFAULT_ENDPOINT", "TrajectoryError", "read_truth_csv", "slam_positions", "trajectory_error"]
