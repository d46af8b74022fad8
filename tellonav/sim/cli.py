"""``tellonav sim``: serve a simulated Tello on loopback until interrupted, and its subcommands.

``tellonav sim --course X`` (no subcommand) serves; ``tellonav sim record`` flies a scripted path straight
into a flight log (:mod:`tellonav.sim.record`, imported only when it runs). Both are registered here.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import types
from collections.abc import Callable
from typing import TYPE_CHECKING

from tellonav.cliargs import add_camera_argument, add_command, add_seed_argument, in_range, ipv4, port
from tellonav.errors import ConfigError
from tellonav.messages import GroundTruth, LinkObserver
from tellonav.sim import limits

if TYPE_CHECKING:
    from tellonav.sim.drone import DroneConfig
    from tellonav.sim.render import RenderOptions
    from tellonav.sim.server import SimConfig, SimServer


def register(subparsers: argparse._SubParsersAction) -> None:
    """``tellonav sim`` (serving) and its subcommands, all of them registered here."""
    sim_sub = _add_serve(subparsers)
    record = add_command(
        sim_sub, "record", run_record, "fly a scripted path in the simulator straight into a flight log (no sockets)",
        "Fly WAYPOINTS over COURSE with the simulated Tello's physics and protocol, render and encode every "
        "30 fps frame, and write video, state (simulator-formatted, driver-parsed), commands and ground truth "
        "with simulated stamps. Reproducible for a --seed; faster than real time. The waypoint format is "
        "documented in tellonav/sim/flightplan.py.",
    )  # fmt: skip
    add_record_arguments(record)


def _add_serve(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """``tellonav sim`` itself, which serves; returns the subparsers of its subcommands."""
    p = add_command(subparsers, "sim", run_sim, "serve a simulated Tello (real UDP protocol) on loopback",
                    "Serve a simulated Tello on a loopback address until Ctrl-C. Without a subcommand it serves; "
                    "`tellonav sim SUBCOMMAND -h` for the others.")  # fmt: skip
    add_sim_arguments(p)
    return p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``tellonav sim record``."""
    p.add_argument("--course", required=True, help="course YAML (config/courses/...)")
    p.add_argument("--path", required=True, help="waypoint YAML (config/paths/...)")
    p.add_argument("--out", required=True, help="log file to write")
    add_drone_arguments(p)
    p.add_argument(
        "--background-scale",
        type=int,
        choices=(1, 2, 4),
        default=4,
        help="room (not markers) rendered at 1/N resolution; 4 keeps recording faster than real time",
    )
    p.add_argument("--supersample", type=int, choices=(1, 2, 3, 4), default=2, help="marker rays per pixel axis")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def run_record(args: argparse.Namespace) -> int:
    from tellonav.sim.record import run_sim_record

    return run_sim_record(args)


def add_drone_arguments(p: argparse.ArgumentParser) -> None:
    """The simulated drone itself and its video: shared by ``sim`` and ``sim record``."""
    add_camera_argument(p)
    p.add_argument("--sdk", choices=("1.3", "2.0"), default="1.3", help="SDK version to speak")
    add_seed_argument(p, "the")
    p.add_argument("--fps", type=in_range(limits.FPS), default=30.0,
                   help=f"video frames per simulated second, {limits.FPS}")
    p.add_argument("--keyframe-interval", type=in_range(limits.KEYFRAME_INTERVAL), default=30,
                   help=f"frames between H.264 keyframes, {limits.KEYFRAME_INTERVAL}")
    p.add_argument("--battery", type=in_range(limits.BATTERY), default=87.0, help="battery at start, percent")
    p.add_argument("--flight-minutes", type=in_range(limits.FLIGHT_MINUTES), default=10.0,
                   help=f"how long a full battery hovers, {limits.FLIGHT_MINUTES} (the drone auto-lands at 10 %%)")
    p.add_argument("--noise", type=in_range(limits.NOISE), default=2.0,
                   help=f"image noise sigma, {limits.NOISE}")
    p.add_argument("--blur", type=in_range(limits.BLUR), default=0.0,
                   help=f"gaussian blur sigma, {limits.BLUR}")
    p.add_argument("--motion-blur", type=in_range(limits.MOTION_BLUR), default=0.0,
                   help=f"motion blur streak length, {limits.MOTION_BLUR}")
    p.add_argument("--exposure", type=in_range(limits.EXPOSURE), default=1.0,
                   help=f"exposure, {limits.EXPOSURE}")


def _loss(text: str) -> str:
    """``--loss`` checked while parsing (returned as given; :func:`parse_loss` reads it again)."""
    from tellonav.sim.faults import parse_loss

    try:
        parse_loss(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--loss: ")) from None
    return text


def drone_config_from_args(args: argparse.Namespace) -> DroneConfig:
    from tellonav.sim.drone import DroneConfig

    return DroneConfig(sdk=args.sdk, seed=args.seed, battery_start_pct=args.battery,
                       flight_minutes=args.flight_minutes)


def render_options_from_args(args: argparse.Namespace, **overrides: object) -> RenderOptions:
    from tellonav.sim.render import RenderOptions

    return RenderOptions(**{**dict(noise_sigma=args.noise, blur_sigma_px=args.blur, motion_blur_px=args.motion_blur,
                                   exposure_gain=args.exposure), **overrides})


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    """The serving options (also usable by other subcommands that build a :class:`SimConfig`)."""
    p.add_argument("--course", help="course YAML (config/courses/...); required to serve")
    add_drone_arguments(p)
    p.add_argument("--address", type=ipv4(loopback=True), default="127.0.0.1",
                   help="loopback address to serve on, in 127.0.0.0/8 (127.0.0.2... for more drones)")
    p.add_argument("--cmd-port", type=port(), default=8889, help="command port (0: any free port)")
    p.add_argument("--state-port", type=port(allow_zero=False), default=8890, help="port state packets are sent to")
    p.add_argument("--video-port", type=port(allow_zero=False), default=11111, help="port video packets are sent to")
    p.add_argument("--time-scale", type=in_range(limits.TIME_SCALE), default=1.0,
                   help=f"how fast the simulated clock runs, {limits.TIME_SCALE}")
    p.add_argument("--video-latency-s", type=in_range(limits.VIDEO_LATENCY), default=0.0,
                   help=f"video delay, {limits.VIDEO_LATENCY} (a real Tello: 1.5-2 s)")
    p.add_argument("--loss", type=_loss, default="0", help="loss probability: P for every channel, or "
                   "command=P,reply=P,state=P,video=P")
    p.add_argument("--stray-prob", type=in_range(limits.PROBABILITY), default=0.0,
                   help="probability of a stray 0xCC packet per state packet")
    p.add_argument("--late-prob", type=in_range(limits.PROBABILITY), default=0.0, help="probability a reply is late")
    p.add_argument("--late-ms", type=in_range(limits.DELAY_MS), default=0.0,
                   help=f"how late a late reply is, {limits.DELAY_MS}")
    p.add_argument("--double-prob", type=in_range(limits.PROBABILITY), default=0.0,
                   help="probability a reply is sent twice")
    p.add_argument("--truth-csv", help="write the ground truth here: stamp_ns,x,y,z,qx,qy,qz,qw (world_T_body)")
    p.add_argument("--truth-hz", type=in_range(limits.TRUTH_HZ), default=20.0,
                   help=f"ground-truth rate, simulated Hz, {limits.TRUTH_HZ}")
    p.add_argument("--nice", type=in_range(limits.NICE), default=limits.DEFAULT_NICE,
                   help=f"lower this process's CPU priority by N, {limits.NICE}: a real Tello renders and encodes "
                        "its video on board, so on a shared machine the SLAM service and controller it serves go "
                        f"first (default {limits.DEFAULT_NICE}; 0 keeps the priority)")


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    """Build the :class:`SimConfig` the serving options describe."""
    from tellonav.sim.faults import FaultConfig, parse_loss
    from tellonav.sim.server import SimConfig

    faults = FaultConfig(seed=args.seed, stray_state_prob=args.stray_prob, reply_late_prob=args.late_prob,
                         reply_late_ms=args.late_ms, reply_double_prob=args.double_prob, **parse_loss(args.loss))
    render = render_options_from_args(args)
    return SimConfig(
        address=args.address, cmd_port=args.cmd_port, state_port=args.state_port, video_port=args.video_port,
        drone=drone_config_from_args(args),
        time_scale=args.time_scale, fps=args.fps, keyframe_interval=args.keyframe_interval,
        video_latency_s=args.video_latency_s, render_options=render, faults=faults,
        ground_truth_hz=args.truth_hz,
    )


class TruthCsvWriter(LinkObserver):
    """Writes each ground truth as a CSV line: simulated ns, this machine's monotonic ns at that
    instant (the clock the driver stamps frames with; empty until the server has started), metres,
    unit quaternion x y z w of ``world_T_body``."""

    def __init__(self, path: str) -> None:
        try:
            self._file = open(path, "w", buffering=1)  # noqa: SIM115 - closed by close()
        except OSError as e:
            raise ConfigError(f"--truth-csv: cannot write {path}: {e}") from e
        self._file.write("stamp_ns,mono_ns,x_m,y_m,z_m,qx,qy,qz,qw\n")
        self.mono_ns_of: Callable[[int], int] | None = None

    def on_ground_truth(self, truth: GroundTruth) -> None:
        t, q = truth.world_T_body.t, truth.world_T_body.quat_xyzw()
        mono = "" if self.mono_ns_of is None else str(self.mono_ns_of(truth.stamp_ns))
        self._file.write(f"{truth.stamp_ns},{mono},{t[0]:.5f},{t[1]:.5f},{t[2]:.5f},"
                         f"{q[0]:.6f},{q[1]:.6f},{q[2]:.6f},{q[3]:.6f}\n")

    def close(self) -> None:
        self._file.close()


def run_sim(args: argparse.Namespace) -> int:
    from tellonav.camera import load_camera
    from tellonav.course import load_course
    from tellonav.sim.server import SimServer

    if not args.course:
        raise ConfigError("tellonav sim: --course FILE is required to serve")
    course = load_course(args.course)
    camera = load_camera(args.camera)
    config = sim_config_from_args(args)
    stop = threading.Event()

    def _on_signal(signum: int, frame: types.FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    writer = TruthCsvWriter(args.truth_csv) if args.truth_csv else None
    _lower_priority(args.nice)
    try:
        server = SimServer(course, camera, config, observer=writer)
        if writer is not None:
            writer.mono_ns_of = server.mono_ns_of
        _serve(server, course.name, stop)
    finally:
        if writer is not None:
            writer.close()
    print("tellonav sim: stopped", file=sys.stderr, flush=True)
    return 0


def _lower_priority(nice: int) -> None:
    """``os.nice``: the renderer's 30 frames a second take most of a core; on a 2-core machine at the
    same priority it delayed the SLAM service's frames (``make demo``: frame -> pose p99 25-32 ms at
    nice 0, 18-25 ms at nice 10). Where the platform has no ``os.nice`` the priority stays."""
    if nice > 0 and hasattr(os, "nice"):
        os.nice(nice)


def _serve(server: SimServer, name: str, stop: threading.Event) -> None:
    with server:
        while not server.wait_video_ready(0.2):  # announce only once frames can flow at once
            server.check()
        c = server.config
        print(f"tellonav sim: serving {name!r} on {c.address}:{server.cmd_port} "
              f"(state -> :{c.state_port}, video -> :{c.video_port}, sdk {c.drone.sdk}, "
              f"time x{c.time_scale:g})", flush=True)
        while not stop.wait(0.2):
            server.check()
