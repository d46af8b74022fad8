"""``tellonav control``: fly a marker course on the SLAM service's pose, or by hand (``--teleop``)."""

from __future__ import annotations

import argparse
import signal
import sys
import types

from tellonav import cliargs
from tellonav.bus import DEFAULT_ENDPOINT, topic
from tellonav.errors import ConfigError
from tellonav.live import add_foxglove_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    p = cliargs.add_command(
        subparsers, "control", run,
        "fly a marker course on the SLAM pose (the thesis's PID and target table), or by hand",
        "Receive the SLAM service's pose over zenoh and fly the drone from the origin marker to the end marker "
        "with the thesis's PID and target table; take off, fly and land, then print a summary. Exit 0 when the "
        "course was completed.",
    )  # fmt: skip
    p.add_argument(
        "--drone", type=cliargs.ipv4(), default="192.168.10.1", help="drone IP (default 192.168.10.1, the real Tello)"
    )
    p.add_argument("--cmd-port", type=cliargs.port(allow_zero=False), default=8889, help="drone command port")
    p.add_argument(
        "--local-ip",
        type=cliargs.ipv4(extra=("auto",)),
        default="auto",
        help="local address to send from; must be the SLAM service's (auto: the same rule it uses)",
    )
    p.add_argument("--name", default="tello1", help="drone name in the zenoh keys (default tello1)")
    p.add_argument("--course", metavar="FILE", help="course file: its marker types and end marker (never positions)")
    for option, path, what in (
        ("--targets", "targets", "target table"),
        ("--config", "control", "gains, tolerances and failsafes"),
    ):
        p.add_argument(option, default=str(cliargs.CONFIG_DIR / path / "thesis.yaml"), metavar="FILE",
                       help=f"{what} (default config/{path}/thesis.yaml)")
    cliargs.add_camera_argument(p, "the camera's intrinsics, for what is in view by the map")
    cliargs.add_endpoint_arguments(
        p,
        listen="zenoh endpoint to listen on",
        connect=f"zenoh endpoint to connect to (default {DEFAULT_ENDPOINT}, the SLAM service or a router)",
    )
    p.add_argument(
        "--video-latency-s",
        type=cliargs.finite_float(0, 10, "s"),
        default=None,
        metavar="S",
        help="starting guess of the video latency (re-estimated in flight), at most the --config's "
        "max_latency_s; overrides --config",
    )
    p.add_argument("--no-prediction", action="store_true", help="do not carry the pose forward by the latency")
    p.add_argument("--teleop", action="store_true", help="a terminal interface: fly by hand, O for autonomy")
    p.add_argument("--wait-s", type=cliargs.finite_float(0, 3600, "s", lo_open=True), default=30.0,
                   help="how long to wait for the SLAM service, (0, 3600] s")
    cliargs.add_log_arguments(p, "control")
    add_foxglove_arguments(p)
    p.add_argument(
        "--check-course",
        action="store_true",
        help="print the hand-offs the target table gives on --course's layout, and exit",
    )


def _load(args: argparse.Namespace):  # -> (ControlConfig, TargetTable, CameraModel, Course | None)
    from dataclasses import replace

    from control.config import load_control_config
    from control.targets import load_target_table
    from tellonav.camera import load_camera
    from tellonav.course import load_course

    config = load_control_config(args.config)
    if args.video_latency_s is not None:
        if not 0.0 <= args.video_latency_s <= config.prediction.max_latency_s:
            raise ConfigError(
                f"--video-latency-s: must be within 0..{config.prediction.max_latency_s} s (max_latency_s of "
                f"{args.config}), got {args.video_latency_s:g}"
            )
        config = replace(config, prediction=replace(config.prediction, video_latency_s=args.video_latency_s))
    if args.no_prediction:
        config = replace(config, prediction=replace(config.prediction, enabled=False))
    table = load_target_table(args.targets)
    course = load_course(args.course) if args.course else None
    if course is not None:
        table = table.with_course(course)
    return config, table, load_camera(args.camera), course


def run(args: argparse.Namespace) -> int:
    try:
        topic(args.name, "control")
    except ConfigError as e:
        raise ConfigError(f"--name: {e}") from None
    config, table, camera, course = _load(args)  # a bad file says so before the controller is imported
    from control.controller import Controller
    from control.node import ControlNode, NodeConfig

    if args.check_course:
        from control.coursecheck import check_course

        if course is None:
            raise ConfigError("--check-course needs --course FILE")
        check = check_course(course, table, camera, config.view)
        print("\n".join(check.lines()))
        return 0 if check.ok else 1
    log_path = cliargs.log_path_from_args(args, "control")
    node_config = NodeConfig(
        name=args.name,
        drone_ip=args.drone,
        drone_port=args.cmd_port,
        local_ip=args.local_ip,
        bus=cliargs.bus_config_from_args(args, connect=(DEFAULT_ENDPOINT,)),
        log_path=log_path,
        wait_for_slam_s=args.wait_s,
        foxglove_port=args.foxglove_port if args.foxglove else None,
    )
    controller = Controller(config, table, camera, autostart=not args.teleop)
    operator = None
    if args.teleop:
        from control.teleop import TerminalOperator

        operator = TerminalOperator(sys.stdin, sys.stdout)
    node = ControlNode(node_config, controller, operator)

    def _on_signal(signum: int, frame: types.FrameType | None) -> None:
        node.request_stop(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    where = f", course {course.name!r}" if course is not None else ""
    print(f"tellonav control: drone {args.drone} as {args.name!r}{where}, end marker {table.end_id}", flush=True)
    if log_path is not None:
        print(f"tellonav control: writing {log_path}", flush=True)
    try:
        if operator is not None:
            with operator:
                summary = node.run()
        else:
            summary = node.run()
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    for line in summary.lines():
        print(f"tellonav control: {line}", flush=True)
    if args.teleop:
        return 0
    return 0 if summary.completed else 1
