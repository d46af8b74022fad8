"""Argument types shared by every ``tellonav`` command, so a bad number or address reads alike everywhere.

    p.add_argument("--fps", type=finite_float(1, 120, "frames/s"), default=30.0)
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--address", type=ipv4(loopback=True), default="127.0.0.1")

A value outside its range stops the command before anything starts, with one line on stderr and exit 2::

    tellonav sim: error: --fps: must be a finite number in [1, 120] frames/s, got inf

(:class:`Parser` makes argparse's errors one line). The ranges are :class:`tellonav.config.Range`, which
the config files' fields and the dataclasses check with the same words.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import re
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

from tellonav.bus import BusConfig
from tellonav.config import Range

SEED_MAX = 2**32 - 1

_ARGUMENT = re.compile(r"^argument (?:\S+/)?(\S+?): ")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line: ``tellonav sim: error: --fps: must be ...``.

    Subcommand parsers are made of the same class (argparse's default), so this holds for every command."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(_ARGUMENT.sub(r"\1: ", message).split())
        self.exit(2, f"{self.prog}: error: {text} (see `{self.prog} -h`)\n")


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    run: Callable[[argparse.Namespace], int],
    help: str,
    description: str | None = None,
) -> argparse.ArgumentParser:
    """The parser of the command ``name``, which ``run`` carries out (its ``func``): ``help`` is its line in
    the list of commands, ``description`` (if any) the head of its own ``-h``."""
    p: argparse.ArgumentParser = subparsers.add_parser(name, help=help, description=description)
    p.set_defaults(func=run)
    return p


class _Number:
    """An argparse ``type`` reading a number of ``range`` (float or, with ``range.integer``, int)."""

    def __init__(self, within: Range) -> None:
        self.range = within

    def __call__(self, text: str) -> float | int:
        r = self.range
        try:
            value: float | int = int(text, 10) if r.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{r.requirement()}, got {text!r}") from None
        if value not in r:
            raise argparse.ArgumentTypeError(f"{r.requirement()}, got {text.strip()}")
        return value

    def __repr__(self) -> str:
        return f"number in {self.range}"


def in_range(within: Range) -> _Number:
    """A number of ``within`` (a :class:`~tellonav.config.Range` a dataclass checks too), for ``type=...``."""
    return _Number(within)


def finite_float(lo: float, hi: float | None, unit: str, *, lo_open: bool = False, hi_open: bool = False) -> _Number:
    """A finite float in ``[lo, hi]`` (``lo_open``/``hi_open``: that end excluded; ``hi=None``: no upper
    bound) in ``unit``, for ``add_argument(type=...)``. NaN and infinities are always refused."""
    return _Number(Range(float(lo), None if hi is None else float(hi), unit, lo_open, hi_open))


def int_range(lo: int, hi: int | None = None, unit: str = "") -> _Number:
    """A whole number in ``lo..hi`` (``hi=None``: ``>= lo``), for ``add_argument(type=...)``."""
    return _Number(Range(lo, hi, unit, integer=True))


def port(*, allow_zero: bool = True) -> _Number:
    """A UDP/TCP port number; 0 (any free port) only where binding takes it."""
    return int_range(0 if allow_zero else 1, 65535)


SEED = int_range(0, SEED_MAX)


class ipv4:  # noqa: N801 - used like the other argparse types
    """A dotted IPv4 address (never a name lookup); ``loopback=True``: only 127.0.0.0/8. With
    ``extra``, those literal words (``auto``) pass through unchanged."""

    def __init__(self, *, loopback: bool = False, extra: tuple[str, ...] = ()) -> None:
        self.loopback = loopback
        self.extra = extra

    def __call__(self, text: str) -> str:
        if text in self.extra:
            return text
        try:
            address = ipaddress.IPv4Address(text.strip())
        except ValueError:
            words = f" or {' or '.join(self.extra)}" if self.extra else ""
            example = "127.0.0.1" if self.loopback else "127.0.0.1 or 192.168.10.1"
            raise argparse.ArgumentTypeError(f"{text!r} is not an IPv4 address (like {example}){words}") from None
        if self.loopback and not address.is_loopback:
            raise argparse.ArgumentTypeError(f"must be a loopback address in 127.0.0.0/8, got {text.strip()}")
        return str(address)

    def __repr__(self) -> str:
        return "loopback IPv4 address" if self.loopback else "IPv4 address"


_ENDPOINT = re.compile(r"^(?:tcp|udp)/(?P<host>\[[0-9A-Fa-f:.]+\]|[^/:\[\]]+):(?P<port>\d{1,5})(?:[?#].*)?$")


def endpoint(text: str) -> str:
    """A zenoh endpoint, ``tcp/HOST:PORT`` (or ``udp/...``, ``unixsock-stream/PATH``), for ``type=...``."""
    if text.startswith("unixsock-stream/") and len(text) > len("unixsock-stream/"):
        return text
    m = _ENDPOINT.match(text)
    if m is None:
        raise argparse.ArgumentTypeError(f"{text!r} is not a zenoh endpoint (like tcp/127.0.0.1:7447)")
    if int(m["port"]) > 65535:
        raise argparse.ArgumentTypeError(f"port {m['port']} of {text!r} must be a whole number in 0..65535")
    return text


def one_line(message: str) -> str:
    """``message`` with its line breaks and runs of spaces folded, for a one-line error."""
    return " ".join(message.split())


# --- options several commands take, spelled and defaulted alike ------------------------------------

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"
DEFAULT_CAMERA = CONFIG_DIR / "cameras" / "tello.yaml"
DEFAULT_SEED = 1
MAX_DURATION_S = 1e9  # 31 years: any real run; threading.Timer takes up to 9.2e9 s
LOG_DIR = Path("logs")


def add_camera_argument(p: argparse.ArgumentParser, help: str = "camera YAML", *, required: bool = False) -> None:
    """``--camera CAMERA.yaml``: the camera's intrinsics and mount (default the Tello's, config/cameras/tello.yaml)."""
    default = None if required else str(DEFAULT_CAMERA)
    text = help if required else f"{help} (default config/cameras/tello.yaml)"
    p.add_argument("--camera", required=required, default=default, metavar="CAMERA.yaml", help=text)


def add_seed_argument(p: argparse.ArgumentParser, whose: str = "the simulator's") -> None:
    """``--seed N``: the seed of the simulator's wobble, noise and faults, default :data:`DEFAULT_SEED`."""
    p.add_argument("--seed", type=SEED, default=DEFAULT_SEED, metavar="N",
                   help=f"{whose} seed of wobble, noise and faults, a whole number >= 0 (default {DEFAULT_SEED})")


def add_duration_argument(p: argparse.ArgumentParser, until: str) -> None:
    """``--duration S``: stop after S seconds; 0 (the default) runs ``until`` what ends it otherwise."""
    p.add_argument("--duration", type=finite_float(0, MAX_DURATION_S, "s"), default=0.0, metavar="S",
                   help=f"stop after S seconds, [0, {MAX_DURATION_S:g}] s (0, the default: {until})")


def add_endpoint_arguments(
    p: argparse.ArgumentParser, *, listen: str, connect: str, port_alias: str | None = None
) -> None:
    """``--listen ENDPOINT`` and ``--connect ENDPOINT`` (each as often as wanted), described by ``listen``
    and ``connect``; :func:`bus_config_from_args` reads them with the command's defaults. ``port_alias``
    (an older spelling, hidden): ``ALIAS PORT`` is ``--listen tcp/127.0.0.1:PORT``."""
    for option, text in (("--listen", listen), ("--connect", connect)):
        p.add_argument(option, action="append", type=endpoint, default=None, metavar="ENDPOINT", help=text)
    if port_alias is not None:
        p.add_argument(port_alias, action=_ListenOnLoopback, type=port(allow_zero=False), dest="listen",
                       help=argparse.SUPPRESS)


class _ListenOnLoopback(argparse.Action):
    """Appends ``tcp/127.0.0.1:PORT`` to ``--listen``'s endpoints."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: str | None = None) -> None:
        setattr(namespace, self.dest, [*(getattr(namespace, self.dest) or []), f"tcp/127.0.0.1:{values}"])


def bus_config_from_args(
    args: argparse.Namespace, *, listen: tuple[str, ...] = (), connect: tuple[str, ...] = ()
) -> BusConfig:
    """The zenoh endpoints :func:`add_endpoint_arguments`' options name; ``listen`` and ``connect`` are
    the command's own defaults, each for its option when that is not given."""
    return BusConfig(
        listen=listen if args.listen is None else tuple(args.listen),
        connect=connect if args.connect is None else tuple(args.connect),
    )


def utc_stamp(now_utc: dt.datetime | None = None) -> str:
    """The UTC date and time that names a default log, like ``20261213T114522Z``."""
    return (now_utc or dt.datetime.now(dt.UTC)).strftime("%Y%m%dT%H%M%SZ")


def default_log_path(command: str, now_utc: dt.datetime | None = None) -> Path:
    """``logs/<UTC date-time>-<command>.mcap``, the flight log a command writes unless told where."""
    return LOG_DIR / f"{utc_stamp(now_utc)}-{command}.mcap"


def default_log_dir(command: str, name: str) -> Path:
    """``logs/<command>-<UTC date-time>-<drone name>`` of the repository: where a whole flight's logs go."""
    return CONFIG_DIR.parent / LOG_DIR / f"{command}-{utc_stamp()}-{name}"


def add_log_arguments(p: argparse.ArgumentParser, command: str) -> None:
    """``--log OUT.mcap`` (default :func:`default_log_path`) and ``--no-log``."""
    p.add_argument("--log", metavar="OUT.mcap", help=f"flight log to write (default logs/<UTC time>-{command}.mcap)")
    p.add_argument("--no-log", action="store_true", help="write no flight log")


def log_path_from_args(args: argparse.Namespace, command: str) -> Path | None:
    """Where :func:`add_log_arguments`' options say the flight log goes; None with ``--no-log``."""
    if args.no_log:
        return None
    return Path(args.log) if args.log else default_log_path(command)
