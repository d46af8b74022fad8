"""``tellonav demo``: the whole system on the simulator, as a newcomer first sees it.

It serves a simulated Tello on 127.0.0.1 (in this process, so the demo can compare with the truth),
starts ``tellonav slam`` as its own process against it, flies the course's scripted path
(``config/paths/thesis2.yaml``) with the driver's rc stream, shows the SLAM's pose live beside the
simulator's truth, then prints the map it built against the course and where the flight log is.
Until the controller arrives, the rc sticks are steered by the simulator's truth, as a motion-capture
system would steer them: the SLAM is watched, not yet trusted with the flight.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from slam import wire
from tellonav.bus import BusConfig, open_session
from tellonav.camera import load_camera
from tellonav.course import Course, load_course
from tellonav.errors import TellonavError
from tellonav.log.flightplan import Reference, TrackingGains, load_flight_plan, track
from tellonav.sim.server import SimConfig, SimServer
from tellonav.tello.commands import CommandChannel
from tellonav.tello.rc import RcSender

REPO = Path(__file__).resolve().parents[1]

# thesis course 2 from the start pose (0, -1.2) facing +y: along the markers, turning right at the corners
# so that the markers stay ahead of the 10.5-degree-down camera, then back towards marker 1.
SCRIPT_THESIS2 = (
    "takeoff",
    "down 40",
    "speed 30",
    "forward 360",
    "cw 90",
    "forward 180",
    "cw 90",
    "forward 240",
    "cw 90",
    "forward 120",
    "land",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="fly a simulated course with live SLAM (what `make demo` runs)")
    p.add_argument("--course", default=str(REPO / "config/courses/thesis2.yaml"))
    p.add_argument("--path", default=str(REPO / "config/paths/thesis2.yaml"), help="waypoints to fly")
    p.add_argument("--camera", default=str(REPO / "config/cameras/tello.yaml"))
    p.add_argument("--log", default="", help="flight log of the SLAM service (default logs/demo-<time>.mcap)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--zenoh", default="tcp/127.0.0.1:7447", help="where the SLAM service listens")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    course = load_course(args.course)
    camera = load_camera(args.camera)
    log_path = Path(args.log or REPO / "logs" / time.strftime("demo-%Y%m%dT%H%M%S.mcap"))
    log_path.parent.mkdir(parents=True, exist_ok=True)
    print(f"demo: simulated Tello on 127.0.0.1 flying '{course.name}' ({len(course.markers)} markers)")
    with SimServer(course, camera, SimConfig(address="127.0.0.1", cmd_port=8889)) as sim:
        slam = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tellonav.cli",
                "slam",
                "--drone",
                "127.0.0.1",
                "--local-cmd-port",
                "9200",
                "--local-ip",
                "127.0.0.1",
                "--name",
                "demo",
                "--listen",
                args.zenoh,
                "--floor",
                "--log",
                str(log_path),
                "--camera",
                args.camera,
            ],
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            return _fly(args, course, sim, slam, log_path)
        finally:
            if slam.poll() is None:
                slam.send_signal(signal.SIGTERM)
                try:
                    slam.wait(15)
                except subprocess.TimeoutExpired:
                    slam.kill()


def _fly(args: argparse.Namespace, course: Course, sim: SimServer, slam: subprocess.Popen, log_path: Path) -> int:
    latest: dict[str, object] = {}
    errors: list[float] = []

    def on_pose(sample) -> None:
        msg = wire.decode_pose(sample.payload.to_bytes())
        latest["pose"] = msg
        truth = sim.ground_truth().world_T_body
        errors.append(float(np.linalg.norm(msg.estimate.world_T_body.t - truth.t)))

    with open_session(BusConfig(connect=(args.zenoh,))) as session:
        session.declare_subscriber("tellonav/demo/pose", on_pose)
        deadline = time.monotonic() + 20
        while not list(session.liveliness().get("tellonav/demo/alive/**", timeout=1.0)):
            if slam.poll() is not None or time.monotonic() > deadline:
                raise TellonavError("the SLAM service did not come up (see its messages above)")
        plan = load_flight_plan(args.path)
        print(f"demo: SLAM service is up; flying {Path(args.path).name} with rc (steered by the simulator's truth)")
        channel = CommandChannel("127.0.0.1", 8889, ("127.0.0.1", 9201))
        rc = RcSender(channel.send_no_reply, 20.0, 0.5)
        stop = threading.Event()
        reporter = threading.Thread(target=_report, args=(sim, latest, stop), daemon=True)
        try:
            channel.send("command")
            reporter.start()
            print("demo: > takeoff")
            channel.send("takeoff", timeout_s=30.0)
            start = sim.ground_truth().world_T_body
            reference = Reference(plan, start.t, start.rpy()[2])
            print(f"demo: > rc along {len(plan.waypoints)} waypoints ({reference.duration_s:.0f} s)")
            t0 = time.monotonic()
            rc.start()
            while (t := time.monotonic() - t0) < reference.duration_s + 2.0:
                sticks = track(reference.sample(t), sim.ground_truth().world_T_body, TrackingGains())
                rc.set(sticks.lr / 100, sticks.fb / 100, sticks.ud / 100, sticks.yaw / 100)
                time.sleep(0.05)
            rc.close()
            print("demo: > land")
            channel.send("land", timeout_s=30.0)
            time.sleep(1.0)
        finally:
            stop.set()
            rc.close()
            channel.close()
        maps = [
            wire.decode_map(r.ok.payload.to_bytes())
            for r in session.get("tellonav/demo/map", timeout=3.0)
            if r.ok is not None
        ]
    if not maps:
        raise TellonavError("the SLAM service published no map")
    _print_map(course, maps[0])
    if errors:
        print(
            f"demo: body position error against the simulator's truth over {len(errors)} poses: "
            f"median {100 * np.median(errors):.1f} cm, 90th percentile {100 * np.percentile(errors, 90):.1f} cm"
        )
    slam.send_signal(signal.SIGTERM)
    slam.wait(20)
    print(f"demo: flight log {log_path} — inspect with: tellonav log info {log_path}")
    return 0


def _report(sim, latest: dict, stop: threading.Event) -> None:
    while not stop.wait(2.0):
        truth = sim.ground_truth().world_T_body
        msg = latest.get("pose")
        if msg is None:
            print(f"demo:   truth x={truth.t[0]:+.2f} y={truth.t[1]:+.2f} z={truth.t[2]:.2f}  slam: searching")
            continue
        est = msg.estimate
        age_s = (time.monotonic_ns() - est.stamp_ns) / 1e9 if est.stamp_ns > 1e15 else float("nan")
        print(
            f"demo:   truth x={truth.t[0]:+.2f} y={truth.t[1]:+.2f} z={truth.t[2]:.2f}  "
            f"slam x={est.world_T_body.t[0]:+.2f} y={est.world_T_body.t[1]:+.2f} z={est.world_T_body.t[2]:.2f} "
            f"yaw={math.degrees(est.world_T_body.rpy()[2]):+.0f}°  markers {list(est.markers_seen)}  "
            f"latency {msg.latency_ms:.0f} ms" + ("" if math.isnan(age_s) else f" age {age_s:.2f} s")
        )


def _print_map(course, m) -> None:
    print(f"demo: the map has {len(m.markers)} of the course's {len(course.markers)} markers")
    print("demo:    id   x (m)   y (m)   z (m)   error (cm)")
    for k in m.markers:
        try:
            truth = course.marker(k.marker_id).world_T_marker
        except KeyError:
            print(f"demo:   {k.marker_id:3d}  (not in the course)")
            continue
        e = 100 * np.linalg.norm(k.world_T_marker.t - truth.t)
        x, y, z = k.world_T_marker.t
        print(f"demo:   {k.marker_id:3d}  {x:+.3f}  {y:+.3f}  {z:+.3f}   {e:5.1f}")
