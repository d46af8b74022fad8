"""``tellonav slam``: arguments, and the wiring of driver / log replay, pipeline, zenoh and flight log."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from slam.cliargs import (
    add_estimator_arguments,
    add_marker_arguments,
    check_marker_ids,
    detector_config_from_args,
    estimator_settings,
)
from slam.estimator import EstimatorConfig
from slam.pipeline import METHODS, SlamPipeline
from slam.service import ControllerGuard, SlamPublisher, SlamService
from slam.sources import live_source, newer_frame, replay_source
from tellonav.bus import DEFAULT_ENDPOINT, open_session, topic
from tellonav.camera import load_camera
from tellonav.cliargs import (
    add_camera_argument,
    add_command,
    add_duration_argument,
    add_endpoint_arguments,
    add_log_arguments,
    bus_config_from_args,
    log_path_from_args,
)
from tellonav.errors import ConfigError
from tellonav.live import add_foxglove_arguments, null_writer, serve_live
from tellonav.log.handler import logging_to
from tellonav.tello.cli import add_link_arguments, link_config_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "slam", run, "live localisation service: pose and map over zenoh",
                    "Localise the drone against ArUco markers with iSAM2 and publish over zenoh "
                    "(tellonav/<name>/pose, map, detections, state, health).")  # fmt: skip
    # the source: --drone ADDR (with its ports) or --replay LOG
    source = p.add_mutually_exclusive_group(required=True)
    add_link_arguments(p, source=source)
    source.add_argument("--replay", metavar="LOG", help="replay a flight log instead of a drone")
    p.add_argument("--realtime", action="store_true", help="with --replay: pace frames by their stamps")
    add_camera_argument(p)
    add_marker_arguments(p)
    add_estimator_arguments(p, METHODS, "isam2", "the Tello's")
    p.add_argument("--no-attitude", action="store_true", help="do not use the Tello's roll/pitch")
    p.add_argument("--map", metavar="MAP.yaml", help="localise against this saved map")
    p.add_argument("--keep-mapping", action="store_true", help="with --map: add markers the map lacks")
    p.add_argument("--name", default="tello1", help="drone name in the zenoh keys (default tello1)")
    add_endpoint_arguments(
        p,
        listen=f"zenoh endpoint to listen on (default {DEFAULT_ENDPOINT}; none when --connect is given)",
        connect="zenoh endpoint (a router) to connect to",
    )
    add_log_arguments(p, "slam")
    add_duration_argument(p, "run on; with --replay: at the end of the log if that comes first")
    p.add_argument(
        "--no-guard",
        action="store_true",
        help="do not send rc 0 0 0 0 when the controller's liveliness disappears in flight",
    )
    add_foxglove_arguments(p)


def _pipeline(args: argparse.Namespace) -> SlamPipeline:
    check_marker_ids(args.dictionary, args.origin, args.marker_sizes)
    camera = load_camera(args.camera)
    detector = detector_config_from_args(args)
    prior = None
    if args.map:
        from slam.mapfile import load_map

        prior = load_map(args.map)
    estimator = EstimatorConfig(
        **estimator_settings(args),
        use_attitude=not args.no_attitude,
        prior_map=prior,
        keep_mapping=bool(args.keep_mapping or prior is None),
    )
    return SlamPipeline(camera, detector, estimator, args.method)


def run(args: argparse.Namespace) -> int:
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
    bus = bus_config_from_args(args, listen=() if args.connect else (DEFAULT_ENDPOINT,))
    flight_log = None
    out = log_path_from_args(args, "slam")
    if out is not None:
        from tellonav.log.writer import FlightLogWriter

        out.parent.mkdir(parents=True, exist_ok=True)
        flight_log = FlightLogWriter.open(out)
        flight_log.write_metadata("slam", {k: str(v) for k, v in vars(args).items() if k != "func"})
        print(f"tellonav slam: writing {out}", file=sys.stderr)
    if flight_log is None and args.foxglove:
        flight_log = null_writer()  # the live view mirrors a writer that keeps nothing
    try:
        with open_session(bus) as session:
            publisher = SlamPublisher(session, args.name)
            service = SlamService(pipeline, publisher, flight_log, latency_from_stamp=bool(args.drone))
            ran = False  # a source that fails before its first frame leaves its error as the only line
            try:
                with serve_live(flight_log, args.foxglove, args.foxglove_port, "slam"), logging_to(flight_log):
                    if args.replay:
                        service.run(replay_source(Path(args.replay), args.realtime, stop, service.stats.skip), stop)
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
        service.newer_frame_waiting = newer_frame(tello)
        try:
            service.run(live_source(tello, stop, on_skipped=service.stats.skip), stop)
        finally:
            if guard is not None:
                guard.close()


def _now() -> int:
    import time

    return time.monotonic_ns()


def _print_summary(service: SlamService) -> None:
    st = service.stats
    m = service.last_map
    # the whole run's latency (frame receipt to pose publication), not health's last 10 s
    print(
        f"tellonav slam: {st.frames} frames, {st.localised} localised, {st.skipped} skipped for a newer one; "
        f"frame -> pose median {st.run_percentile(50):.1f} ms p99 {st.run_percentile(99):.1f} ms (detection and "
        f"localisation p99 {st.compute.percentile(99):.1f} ms, of it CPU {st.compute_cpu.percentile(99):.1f} ms); map: "
        f"{len(m.markers) if m else 0} markers",
        file=sys.stderr,
    )
