"""``tellonav slam``: arguments, and the wiring of driver / log replay, pipeline, zenoh and flight log."""

from __future__ import annotations

import argparse
import datetime as dt
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from slam.cli import add_border_margin, check_marker_ids, marker_sizes_arg
from slam.detect import DetectorConfig
from slam.estimator import EstimatorConfig
from slam.pipeline import METHODS, SlamPipeline
from slam.service import ControllerGuard, SlamPublisher, SlamService, live_source, open_bus, replay_source
from tellonav.bus import DEFAULT_ENDPOINT, topic
from tellonav.camera import load_camera
from tellonav.cliargs import endpoint, finite_float, in_range, int_range
from tellonav.course import MARKER_SIZE
from tellonav.errors import ConfigError
from tellonav.tello.cli import add_link_arguments, link_config_from_args

REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"
MAX_DURATION_S = 1e9  # 31 years: any real run; threading.Timer takes up to 9.2e9 s


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "slam",
        help="live localisation service: pose and map over zenoh",
        description="Localise the drone against ArUco markers with iSAM2 and publish over zenoh "
        "(tellonav/<name>/pose, map, detections, state, health).",
    )
    # the source: --drone ADDR (with its ports) or --replay LOG
    add_link_arguments(p, drone_required=True)
    p.add_argument("--replay", metavar="LOG", help="replay a flight log instead of a drone")
    p.add_argument("--realtime", action="store_true", help="with --replay: pace frames by their stamps")
    p.add_argument("--camera", default=str(REPO_CONFIG / "cameras" / "tello.yaml"), metavar="CAMERA.yaml")
    p.add_argument("--dictionary", default="DICT_7X7_100")
    p.add_argument("--marker-size", type=in_range(MARKER_SIZE), default=0.0957, metavar="M",
                   help=f"marker side, {MARKER_SIZE} (default 0.0957)")
    p.add_argument("--marker-sizes", type=marker_sizes_arg, default={}, metavar="ID=M,...",
                   help="per-id sizes, e.g. 3=0.15,7=0.2")
    add_border_margin(p)
    p.add_argument("--origin", type=int_range(0), default=1, metavar="ID")
    p.add_argument("--origin-mount", choices=("floor", "wall"), default="floor")
    p.add_argument("--method", choices=METHODS, default="isam2")
    p.add_argument("--floor", action="store_true", help="every marker lies flat on the floor")
    p.add_argument("--no-attitude", action="store_true", help="do not use the Tello's roll/pitch")
    p.add_argument("--tof", action="store_true", help="use the ToF height above the floor")
    p.add_argument("--no-velocity", action="store_true", help="do not use the Tello's velocity as a motion model")
    p.add_argument("--map", metavar="MAP.yaml", help="localise against this saved map")
    p.add_argument("--keep-mapping", action="store_true", help="with --map: add markers the map lacks")
    p.add_argument("--name", default="tello1", help="drone name in the zenoh keys (default tello1)")
    p.add_argument(
        "--listen",
        action="append",
        type=endpoint,
        default=None,
        metavar="ENDPOINT",
        help=f"zenoh endpoint to listen on (default {DEFAULT_ENDPOINT}; none when --connect is given)",
    )
    p.add_argument("--connect", action="append", type=endpoint, default=[], metavar="ENDPOINT")
    p.add_argument("--log", metavar="OUT.mcap", help="flight log to write (default logs/<time>-slam.mcap)")
    p.add_argument("--no-log", action="store_true", help="write no flight log")
    p.add_argument(
        "--duration",
        type=finite_float(0, MAX_DURATION_S, "s"),
        default=0.0,
        metavar="S",
        help="stop after S seconds (0: run on; with --replay: at the end of the log if that comes first)",
    )
    p.add_argument(
        "--no-guard",
        action="store_true",
        help="do not send rc 0 0 0 0 when the controller's liveliness disappears in flight",
    )
    p.set_defaults(func=run)


def _pipeline(args: argparse.Namespace) -> SlamPipeline:
    check_marker_ids(args.dictionary, args.origin, args.marker_sizes)
    camera = load_camera(args.camera)
    detector = DetectorConfig(
        dictionary=args.dictionary,
        marker_size_m=args.marker_size,
        sizes_m=args.marker_sizes,
        border_fraction=args.border_margin,
    )
    prior = None
    if args.map:
        from slam.mapfile import load_map

        prior = load_map(args.map)
    estimator = EstimatorConfig(
        origin_id=args.origin,
        origin_mount=args.origin_mount,
        dictionary=args.dictionary,
        floor=args.floor,
        use_attitude=not args.no_attitude,
        use_tof=args.tof,
        use_velocity=not args.no_velocity,
        prior_map=prior,
        keep_mapping=bool(args.keep_mapping or prior is None),
    )
    return SlamPipeline(camera, detector, estimator, args.method)


def run(args: argparse.Namespace) -> int:
    if bool(args.drone) == bool(args.replay):
        raise ConfigError("give exactly one source: --drone ADDR or --replay LOG")
    try:
        topic(args.name, "pose")
    except ConfigError as e:
        raise ConfigError(f"--name: {e}") from None
    if args.replay and not Path(args.replay).is_file():
        what = "a directory" if Path(args.replay).is_dir() else "no such file"
        raise ConfigError(f"--replay: {args.replay}: {what} (expected a flight log, .mcap)")
    pipeline = _pipeline(args)
    stop = threading.Event()
    # A daemon timer, cancelled on the way out: the process ends when the replay does, not S seconds later.
    timer = threading.Timer(args.duration, stop.set) if args.duration > 0 else None
    if timer is not None:
        timer.daemon = True
        timer.start()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        return _run(args, pipeline, stop)
    finally:
        if timer is not None:
            timer.cancel()


def _run(args: argparse.Namespace, pipeline: SlamPipeline, stop: threading.Event) -> int:
    # the service listens for its controller unless it connects to a router (then the router listens)
    listen = args.listen if args.listen is not None else ([] if args.connect else [DEFAULT_ENDPOINT])
    flight_log = None
    if not args.no_log:
        from tellonav.log.writer import FlightLogWriter

        out = (
            Path(args.log)
            if args.log
            else Path("logs") / (dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ") + "-slam.mcap")
        )
        out.parent.mkdir(parents=True, exist_ok=True)
        flight_log = FlightLogWriter.open(out)
        flight_log.write_metadata("slam", {k: str(v) for k, v in vars(args).items() if k != "func"})
        print(f"tellonav slam: writing {out}", file=sys.stderr)
    try:
        with open_bus(listen, args.connect) as session:
            publisher = SlamPublisher(session, args.name)
            service = SlamService(pipeline, publisher, flight_log, latency_from_stamp=bool(args.drone))
            ran = False  # a source that fails before its first frame leaves its error as the only line
            try:
                if args.replay:
                    service.run(replay_source(Path(args.replay), args.realtime, stop), stop)
                else:
                    _run_live(args, service, flight_log, stop, session)
                ran = True
            except KeyboardInterrupt:
                ran = True
            finally:
                stop.set()
                service.publish_health(_now(), "stopped")
                publisher.close()
                if ran or service.stats.frames:
                    _print_summary(service)
    finally:
        if flight_log is not None:
            flight_log.close()
    return 0


def _run_live(
    args: argparse.Namespace, service: SlamService, flight_log: Any, stop: threading.Event, session: Any
) -> None:
    from tellonav.tello.link import Tello

    with Tello(link_config_from_args(args), observer=flight_log) as tello:
        tello.connect()
        tello.streamon()
        guard = None
        if not args.no_guard:
            guard = ControllerGuard(session, args.name, tello.channel.send_no_reply, lambda: tello.state, flight_log)
        try:
            service.run(live_source(tello, stop), stop)
        finally:
            if guard is not None:
                guard.close()


def _now() -> int:
    import time

    return time.monotonic_ns()


def _print_summary(service: SlamService) -> None:
    st = service.stats
    m = service.last_map
    print(
        f"tellonav slam: {st.frames} frames, {st.localised} localised, latency median "
        f"{st.percentile(50):.1f} ms p99 {st.percentile(99):.1f} ms; map: "
        f"{len(m.markers) if m else 0} markers",
        file=sys.stderr,
    )
