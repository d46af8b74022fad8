"""The ``tellonav`` command. Each room registers its own subcommands; this module only dispatches.

A subcommand module exposes ``register(subparsers)`` which adds parsers whose ``func`` attribute
takes the parsed arguments and returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from tellonav.cliargs import Parser, one_line
from tellonav.errors import TellonavError

# Modules that add subcommands, in the order ``tellonav --help`` lists them.
SUBCOMMAND_MODULES = (
    "tellonav.sim.cli",
    "tellonav.tello.cli",
    "tellonav.log.cli",
    "slam.cli",
    "slam.service_cli",
    "control.cli",
    "tellonav.fly",
    "tellonav.router",
    "tellonav.demo",
    "tellonav.tools.eval_cli",
    "tellonav.tools.report_cli",
    "tellonav.tools.markers_cli",
    "tellonav.tools.calibrate_cli",
)
# The modules that register each command: a command line naming one imports only those (a bad option is
# then refused before gtsam, OpenCV and PyAV load); anything else (help, an unknown command) imports all.
# A command's own subcommands (``sim record``) come with it. tests/test_cli_hostile.py checks the table.
COMMAND_MODULES = {
    "sim": ("tellonav.sim.cli",),
    "status": ("tellonav.tello.cli",),
    "record": ("tellonav.log.cli",),
    "log": ("tellonav.log.cli",),
    "map": ("slam.cli",),
    "slam": ("slam.service_cli",),
    "control": ("control.cli",),
    "fly": ("tellonav.fly",),
    "router": ("tellonav.router",),
    "demo": ("tellonav.demo",),
    "eval": ("tellonav.tools.eval_cli",),
    "report": ("tellonav.tools.report_cli",),
    "markers": ("tellonav.tools.markers_cli",),
    "calibrate": ("tellonav.tools.calibrate_cli",),
}


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``tellonav`` parser; given the command line, only with the command it names (all without)."""
    parser = Parser(
        prog="tellonav",
        description="Marker SLAM and autonomous flight for the Tello, with a simulated Tello.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    command = next((a for a in argv or () if not a.startswith("-")), None)
    wanted = COMMAND_MODULES.get(command or "", SUBCOMMAND_MODULES)
    for name in SUBCOMMAND_MODULES:
        if name in wanted:
            importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2) if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except TellonavError as e:
        print(f"tellonav: error: {one_line(str(e))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tellonav: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (`tellonav log info X | head`): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
