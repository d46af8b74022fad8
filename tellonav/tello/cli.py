"""``tellonav status``: connect to a Tello (or the simulator), print battery, state and SDK, exit."""

from __future__ import annotations

import argparse
import math

from tellonav.cliargs import add_command, finite_float, ipv4, port
from tellonav.tello.link import Tello, TelloConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "status", run_status, "connect to a Tello and print its battery, state and SDK version",
                    "Connect to a Tello (real or simulated), print battery, state and SDK, and exit.")  # fmt: skip
    add_link_arguments(p)
    p.add_argument("--timeout", type=finite_float(0, 60, "s", lo_open=True), default=TelloConfig().query_timeout_s,
                   help="per-attempt reply timeout, (0, 60] s")


def add_link_arguments(p: argparse.ArgumentParser, source: argparse._ActionsContainer | None = None) -> None:
    """The drone's address and every local port, as ``status``, ``record`` and ``slam`` take them. With
    ``source`` (a mutually exclusive group: ``slam``'s --drone or --replay), --drone goes there, without
    a default."""
    d = TelloConfig()
    if source is not None:
        source.add_argument("--drone", type=ipv4(),
                            help="drone IP: the simulator (127.0.0.x) or a real Tello (192.168.10.1)")
    else:
        p.add_argument("--drone", type=ipv4(), default=d.drone_ip,
                       help=f"drone IP (default {d.drone_ip}, the real Tello)")
    p.add_argument("--cmd-port", type=port(allow_zero=False), default=d.drone_cmd_port, help="drone command port")
    p.add_argument("--local-ip", type=ipv4(extra=("auto",)), default=d.local_ip,
                   help="local address to bind (auto: the drone's own for 127.x, else the interface routing to it)")
    p.add_argument("--local-cmd-port", type=port(), default=d.local_cmd_port, help="local command port (0: any)")
    p.add_argument("--state-port", type=port(), default=d.state_port, help="local port receiving state")
    p.add_argument("--video-port", type=port(), default=d.video_port, help="local port receiving video")


def link_config_from_args(args: argparse.Namespace, **overrides: object) -> TelloConfig:
    """The TelloConfig that :func:`add_link_arguments`' options describe."""
    fields: dict[str, object] = dict(
        drone_ip=args.drone,
        drone_cmd_port=args.cmd_port,
        local_ip=args.local_ip,
        local_cmd_port=args.local_cmd_port,
        state_port=args.state_port,
        video_port=args.video_port,
    )
    return TelloConfig(**{**fields, **overrides})


def run_status(args: argparse.Namespace) -> int:
    cfg = link_config_from_args(args, query_timeout_s=args.timeout, connect_state_timeout_s=max(args.timeout, 1.0))
    with Tello(cfg) as tello:
        s = tello.connect()
        battery = tello.query_battery()
        sdk = tello.query_sdk()
        print(f"drone        {cfg.drone_ip}:{cfg.drone_cmd_port}")
        print(f"sdk          {sdk} (state packets: SDK {s.sdk})")
        print(f"battery      {battery * 100:.0f} %")
        print(f"height       {s.height_m:.2f} m   tof {s.tof_m:.2f} m   baro {s.baro_m:.2f} m")
        print(
            f"attitude     roll {math.degrees(s.roll_rad):.1f}  pitch {math.degrees(s.pitch_rad):.1f}"
            f"  yaw {math.degrees(s.yaw_rad):.1f} deg (forward-left-up)"
        )
        print("velocity     {:.2f} {:.2f} {:.2f} m/s".format(*s.velocity_mps))
        print(f"temperature  {s.temp_low_c:.0f}..{s.temp_high_c:.0f} C   flight time {s.flight_time_s:.0f} s")
        tello.check()
    return 0
