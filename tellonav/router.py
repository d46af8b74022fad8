"""``tellonav router``: a zenoh router that joins the processes of several drones or machines.

A Python session in router mode (the ``zenohd`` router is not on PyPI): every ``tellonav slam``,
``tellonav control`` and viewer given ``--connect`` to it opens as a client and the router routes
between them. Runs until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import threading
import types

from tellonav.bus import DEFAULT_ENDPOINT, open_session
from tellonav.cliargs import add_command, add_endpoint_arguments, bus_config_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "router", run, "a zenoh router joining several drones' SLAM services and controllers",
                    "Route zenoh traffic between processes that --connect to it (several drones, several machines). "
                    "Runs until Ctrl-C.")  # fmt: skip
    add_endpoint_arguments(
        p,
        listen=f"where to listen (default {DEFAULT_ENDPOINT}; tcp/0.0.0.0:7447 to join other machines)",
        connect="another router to join",
    )


def run(args: argparse.Namespace) -> int:
    bus = bus_config_from_args(args, listen=(DEFAULT_ENDPOINT,))
    stop = threading.Event()

    def _on_signal(signum: int, frame: types.FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    with open_session(bus, mode="router"):
        print(f"tellonav router: routing on {', '.join(bus.listen)}", flush=True)
        stop.wait()
    print("tellonav router: stopped", flush=True)
    return 0
