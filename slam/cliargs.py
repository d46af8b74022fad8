"""The options ``tellonav map build`` and ``tellonav slam`` share: the markers (dictionary, sizes, the
border rule) and the estimator's frame (origin marker and mount, floor, velocity), spelled, checked and
defaulted alike. The generic ones (camera, zenoh endpoints, logs, seed, duration) are
:mod:`tellonav.cliargs`'."""

from __future__ import annotations

import argparse
from typing import Any

from slam.build import MOUNTS
from slam.config import EstimatorConfig
from slam.detect import BORDER_MARGIN, DetectorConfig
from slam.inputs import parse_marker_sizes
from tellonav.cliargs import in_range, int_range
from tellonav.config import Range
from tellonav.course import MARKER_SIZE
from tellonav.errors import ConfigError, InputError
from tellonav.markers import check_dictionary, dictionary_size

BRIDGE_GAPS_S = Range(0.0, 30.0, "s")
BRIDGE_DEFAULT_S = EstimatorConfig.coast_max_ns * 1e-9

METHOD_HELP = {
    "isam2": "iSAM2, frame by frame",
    "batch": "Levenberg-Marquardt over the full graph",
    "chain": "the thesis's marker-to-marker chain",
}


def marker_sizes_arg(text: str) -> dict[int, float]:
    """``--marker-sizes ID=M,...`` checked while parsing."""
    try:
        return parse_marker_sizes(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("marker sizes: ")) from None


def add_marker_arguments(p: argparse.ArgumentParser) -> None:
    """``--dictionary``, ``--marker-size``, ``--marker-sizes`` and ``--border-margin`` (the detector's
    border rule); :func:`check_marker_ids` checks the ids against the dictionary once parsed."""
    d = DetectorConfig()
    p.add_argument("--dictionary", default=d.dictionary, help=f"ArUco dictionary (default {d.dictionary})")
    p.add_argument("--marker-size", type=in_range(MARKER_SIZE), default=d.marker_size_m, metavar="M",
                   help=f"marker side, {MARKER_SIZE} (default {d.marker_size_m:g})")
    p.add_argument("--marker-sizes", type=marker_sizes_arg, default={}, metavar="ID=M,...",
                   help="per-id sizes, e.g. 3=0.15,7=0.2")
    p.add_argument("--border-margin", type=in_range(BORDER_MARGIN), default=d.border_fraction, metavar="FRACTION",
                   help="drop a marker with a corner within this fraction of the image's width/height from its "
                   f"edge, {BORDER_MARGIN} (default {d.border_fraction:g}, the thesis's rule; 0 keeps them all, "
                   "e.g. for a single photo)")


def detector_config_from_args(args: argparse.Namespace) -> DetectorConfig:
    """The :class:`DetectorConfig` :func:`add_marker_arguments`' options describe."""
    return DetectorConfig(dictionary=args.dictionary, marker_size_m=args.marker_size, sizes_m=args.marker_sizes,
                          border_fraction=args.border_margin)


def add_estimator_arguments(p: argparse.ArgumentParser, methods: tuple[str, ...], method: str, source: str) -> None:
    """``--origin``, ``--origin-mount``, ``--method`` (one of ``methods``, default ``method``), ``--floor``,
    ``--no-velocity``, ``--no-heading``, ``--tof`` and ``--bridge-gaps`` (of ``source``'s state: "the
    logged", "the Tello's")."""
    p.add_argument("--origin", type=int_range(0), default=1, metavar="ID",
                   help="marker whose frame is the world (default 1)")
    p.add_argument("--origin-mount", choices=MOUNTS, default="floor", help="origin marker on the floor or a wall")
    p.add_argument("--method", choices=methods, default=method,
                   help="; ".join(f"{m}: {METHOD_HELP[m]}" for m in methods) + f" (default {method})")
    p.add_argument("--floor", action="store_true", help="every marker lies flat on the floor (z = 0)")
    p.add_argument("--no-velocity", action="store_true", help=f"do not use {source} state's velocity as a motion model")
    p.add_argument("--no-heading", action="store_true",
                   help=f"do not hold the keyframes' heading to {source} state's yaw")
    p.add_argument("--tof", action="store_true",
                   help=f"hold the camera's height to {source} state's ToF range (a floor origin: the floor is its "
                   "plane; over a floor without tables or steps)")
    p.add_argument("--bridge-gaps", type=in_range(BRIDGE_GAPS_S), default=BRIDGE_DEFAULT_S, metavar="S",
                   help=f"carry the pose across up to S seconds with no marker in view on {source} state's attitude "
                   "and velocity, so markers first seen after it are mapped (loosely, with their uncertainty); "
                   f"{BRIDGE_GAPS_S}, 0: off (default {BRIDGE_DEFAULT_S:g})")


def estimator_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The estimator's settings :func:`add_estimator_arguments`' options (and ``--dictionary``) give, by the
    names :class:`~slam.config.EstimatorConfig` and :class:`~slam.build.BuildConfig` both take them.
    ConfigError for ``--tof`` with a wall origin: the floor's height in its world is not known."""
    if args.tof and args.origin_mount != "floor":
        raise ConfigError("--tof: the floor's height is known only with a floor origin (--origin-mount floor)")
    return {"origin_id": args.origin, "origin_mount": args.origin_mount, "dictionary": args.dictionary,
            "floor": args.floor, "use_velocity": not args.no_velocity, "use_heading": not args.no_heading,
            "use_tof": args.tof,
            "coast_max_ns": round(args.bridge_gaps * 1e9)}  # fmt: skip


def check_marker_ids(dictionary: str, origin: int, sizes: dict[int, float]) -> None:
    """``--dictionary`` known, ``--origin`` and the ids of ``--marker-sizes`` in it (ConfigError naming the option)."""
    try:
        check_dictionary(dictionary)
    except ConfigError as e:
        raise ConfigError(f"--dictionary: {e}") from None
    n = dictionary_size(dictionary)
    if not 0 <= origin < n:
        raise ConfigError(f"--origin: marker {origin} is not in {dictionary} (0..{n - 1})")
    outside = sorted(i for i in sizes if not 0 <= i < n)
    if outside:
        raise ConfigError(f"--marker-sizes: marker {outside[0]} is not in {dictionary} (0..{n - 1})")
