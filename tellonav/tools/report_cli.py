"""``tellonav report LOG --out DIR``: figures, an MP4 and a summary of one flight.

The edge of :mod:`tellonav.tools.report` (the series), :mod:`tellonav.tools.report_plots` (the PNGs) and
:mod:`tellonav.tools.report_video` (the MP4). LOG is a flight log (.mcap: the SLAM service's, or the
simulator recorder's) or a ``tellonav fly`` logs directory (``slam.mcap``, ``control.mcap``, ``truth.csv``).
The truth is ``--truth FILE`` (what ``tellonav eval`` reads as its TRUTH, with its options), else the
log's ``/sim/ground_truth``, else the directory's ``truth.csv``; the comparison is ``tellonav eval``'s.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tellonav.cliargs import add_command
from tellonav.errors import ConfigError, InputError
from tellonav.tools.eval_cli import MCAP_MAGIC, Loaded, add_comparison_arguments, eval_config, load
from tellonav.tools.trajectory import NS_PER_S, SIM_TRUTH_TOPIC, SLAM_BODY_TOPIC

DEFAULT_CAMERA = Path(__file__).resolve().parents[2] / "config/cameras/tello.yaml"
FLY_FILES = ("slam.mcap", "control.mcap", "truth.csv")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "report",
        run,
        help="figures, an MP4 and a summary of one flight",
        description="Write into DIR: trajectory.png (from above and in 3-D, equal axes, with the markers), "
        "errors.png (position and heading error against the truth), markers.png (each marker's position "
        "uncertainty from the map's covariance), control.png (the controller's x, y, z, yaw errors and the "
        "hand-offs), flight.mp4 (the camera with the detected markers beside the path growing in 3-D), "
        "summary.json and summary.md. LOG is a flight log (.mcap) or a `tellonav fly` logs directory "
        "(slam.mcap, control.mcap, truth.csv). The truth: --truth FILE, else the log's /sim/ground_truth, "
        "else the directory's truth.csv; truth time = log time + --offset.",
    )
    p.add_argument("log", metavar="LOG", help="a flight log (.mcap) or a `tellonav fly` logs directory")
    p.add_argument("--out", required=True, metavar="DIR", help="where the report goes (made if missing)")
    p.add_argument(
        "--truth",
        metavar="FILE",
        help="the true trajectory: a TUM file, a truth CSV, a Motive CSV export or a flight log with "
        f"{SIM_TRUTH_TOPIC}",
    )
    add_comparison_arguments(p)
    p.add_argument(
        "--camera",
        metavar="CAMERA.yaml",
        help="for detecting markers when the log has no /slam/detections (default: the log's, else "
        "config/cameras/tello.yaml)",
    )
    p.add_argument("--no-video", action="store_true", help="write no MP4")
    p.set_defaults(truth_topic=None, estimate_topic=None)


# ----------------------------------------------------------------------------------- the inputs


@dataclass(frozen=True)
class Inputs:
    """The flight's files: ``main`` has the video and the SLAM's topics; ``control`` the controller's log;
    ``truth_csv`` a directory's truth.csv."""

    main: Path
    control: Path | None
    truth_csv: Path | None


def _is_mcap(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError as e:
        raise InputError(f"{path}: cannot read the flight log: {e.strerror or e}") from None


def find_inputs(text: str) -> Inputs:
    path = Path(text)
    if path.is_dir():
        main = path / "slam.mcap"
        if not main.is_file():
            logs = sorted(p.name for p in path.glob("*.mcap"))
            has = f"it has {', '.join(logs)}" if logs else "it has no .mcap file"
            raise InputError(f"{path}: not a `tellonav fly` logs directory: no slam.mcap ({has}; give that file)")
        control = path / "control.mcap"
        truth = path / "truth.csv"
        return Inputs(main, control if control.is_file() else None, truth if truth.is_file() else None)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory (expected a flight log .mcap or a fly directory)")
    if not _is_mcap(path):
        raise InputError(f"{path}: not a flight log: it does not start with the MCAP magic bytes")
    return Inputs(path, None, None)


def _out_dir(text: str) -> Path:
    out = Path(text)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out: {out} is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out: cannot make {out}: {e.strerror or e}") from None
    return out


def _counts(path: Path) -> tuple[dict[str, int], dict[str, dict[str, str]]]:
    from tellonav.log.reader import open_log

    with open_log(path) as log:
        return {c.topic: c.message_count for c in log.summary().channels}, log.metadata()


def _read_records(inputs: Inputs) -> Any:
    from tellonav.log.reader import open_log
    from tellonav.tools.report import REPORT_TOPICS, collect

    # streamed, not listed: a long flight's video would otherwise sit in memory only for its stamps
    with contextlib.ExitStack() as stack:
        logs = [stack.enter_context(open_log(p)) for p in (inputs.main, inputs.control) if p is not None]
        return collect(itertools.chain.from_iterable(log.messages(REPORT_TOPICS) for log in logs), str(inputs.main))


def _truth(args: argparse.Namespace, inputs: Inputs, counts: dict[str, int]) -> Loaded | None:
    if args.truth:
        return load(args.truth, "truth", args)
    for o in ("truth_body", "truth_frame_body"):
        if getattr(args, o):
            raise ConfigError(f"--{o.replace('_', '-')}: only with a Motive CSV as --truth")
    if counts.get(SIM_TRUTH_TOPIC):
        return load(str(inputs.main), "truth", argparse.Namespace(**{**vars(args), "truth_topic": SIM_TRUTH_TOPIC}))
    if inputs.truth_csv is not None:
        return load(str(inputs.truth_csv), "truth", args)
    return None


def _course_of(metadata: dict[str, dict[str, str]]) -> Any:
    """The course the log names (the simulator recorder's run record), or None."""
    from tellonav.course import load_course
    from tellonav.log.topics import RUN_METADATA_NAME

    name = metadata.get(RUN_METADATA_NAME, {}).get("course")
    if not name or not Path(name).is_file():
        return None
    try:
        return load_course(name)
    except ConfigError:
        return None


def _detector(args: argparse.Namespace, metadata: dict[str, dict[str, str]], course: Any) -> Any:
    """``detect(image, stamp_ns) -> FrameMarks`` with the project's detector, configured as the log says."""
    from slam.detect import DetectorConfig, MarkerDetector
    from tellonav.camera import load_camera
    from tellonav.tools.report import FrameMarks, Mark

    slam = metadata.get("slam", {})
    run = metadata.get("tellonav.run", {})
    camera_path = args.camera or slam.get("camera") or run.get("camera") or str(DEFAULT_CAMERA)
    camera = load_camera(camera_path)
    config = DetectorConfig()
    if course is not None:
        config = DetectorConfig(
            dictionary=course.dictionary, marker_size_m=course.marker_size_m, sizes_m=course.sizes()
        )
    elif slam.get("dictionary"):
        config = DetectorConfig(dictionary=slam["dictionary"], marker_size_m=float(slam.get("marker_size", 0.0957)))
    detector = MarkerDetector(config)

    def detect(image: np.ndarray, stamp_ns: int) -> FrameMarks:
        found = detector.detect(image, camera, stamp_ns)
        return FrameMarks(stamp_ns, tuple(Mark(d.marker_id, np.asarray(d.corners_px)) for d in found.detections))

    return detect


# ----------------------------------------------------------------------------------- the report


def _truth_in_world(ev: Any, truth_m: np.ndarray) -> np.ndarray:
    """The truth's positions moved into the estimate's world (the alignment undone), for the drawings."""
    R, t, s = ev.truth_T_estimate.R, ev.truth_T_estimate.t, ev.scale
    return np.asarray((truth_m - t) @ R / s)


def _on_log_clock(truth: Any, stamps_ns: Any) -> Any:
    """``truth`` restamped on the log's clock (``stamps_ns``), so the video grows it with its pictures."""
    from tellonav.tools.trajectory import Trajectory

    return Trajectory(stamps_ns, truth.positions_m, truth.quat_xyzw, truth.source, truth.notes)


def run(args: argparse.Namespace) -> int:
    from tellonav.tools import report_plots as plots
    from tellonav.tools.report import flight_span_ns, heading_errors_rad, markers_from_course

    config = eval_config(args)
    inputs = find_inputs(args.log)
    out = _out_dir(args.out)
    if args.camera:  # read now, so a bad one is refused before the logs are
        from tellonav.camera import load_camera

        load_camera(args.camera)
    counts, metadata = _counts(inputs.main)
    records = _read_records(inputs)
    estimate = load(str(inputs.main), "estimate", args) if counts.get(SLAM_BODY_TOPIC) else None
    truth = _truth(args, inputs, counts)
    if estimate is None and truth is None:
        raise InputError(f"{inputs.main}: no trajectory to report: no {SLAM_BODY_TOPIC}, no truth (give --truth)")
    ev = None
    notes: list[str] = []
    if estimate is not None and truth is not None:
        from tellonav.tools.evaluation import evaluate

        try:
            ev = evaluate(estimate.trajectory, truth.trajectory, config)
        except InputError as e:
            if args.truth:  # asked for: an error; found beside the log: the rest of the report still stands
                raise
            notes.append(f"cannot compare with {truth.trajectory.source}: {e}")
            print(f"tellonav report: {notes[-1]}", file=sys.stderr)
    est_traj = estimate.trajectory if estimate is not None else None
    truth_traj = truth.trajectory if truth is not None else None
    span = flight_span_ns(records, est_traj, truth_traj)
    assert span is not None  # a trajectory is there
    t0 = span[0]
    course = _course_of(metadata)
    notes += records.notes
    markers = records.markers
    markers_label = "markers (the SLAM's map)"
    if not markers and course is not None:
        markers, markers_label = markers_from_course(course), "markers (the course file)"
        notes.append("the log has no map: the markers drawn are the course's")
    elif not markers:
        notes.append("the log has no map and names no course: no markers drawn")
    name = Path(args.log).name
    written: list[str] = []

    def save(fig: Any, file: str) -> None:
        plots.save(fig, out / file)
        written.append(file)

    # the truth drawn in the estimate's world: the alignment undone; the truth alone: its own frame
    truth_world = None
    truth_stamps = None
    if truth_traj is not None:
        truth_world = truth_traj.positions_m if ev is None else _truth_in_world(ev, truth_traj.positions_m)
        # on the log's clock: truth time = log time + offset (the one found, else the one given)
        truth_stamps = truth_traj.stamps_ns - round((args.offset if ev is None else ev.offset_s) * NS_PER_S)
    save(
        plots.trajectory_figure(
            est_traj.positions_m if est_traj is not None else None,
            truth_world,
            markers,
            title=f"{name}: trajectory and markers",
            markers_label=markers_label,
        ),
        "trajectory.png",
    )
    heading = None
    if ev is not None and est_traj is not None and truth_traj is not None:
        heading = heading_errors_rad(ev, est_traj, truth_traj)
        t_s = ev.stamps_s - t0 / NS_PER_S
        save(
            plots.errors_figure(
                t_s,
                ev.errors_m,
                ev.estimate_m - ev.truth_m,
                np.degrees(heading),
                rmse_m=ev.ate.rmse,
                title=f"{name}: SLAM estimate against {Path(truth_traj.source.split(' ')[0]).name} "
                f"(offset {ev.offset_s:.3f} s, align {ev.align}, {ev.matched} poses)",
                handoffs=records.handoffs,
                t0_ns=t0,
            ),
            "errors.png",
        )
    elif estimate is not None and truth is None:
        notes.append("no truth (the log has no /sim/ground_truth; give --truth): no errors.png, no ATE")
    note = (
        None
        if records.map_has_covariance
        else (
            "The log's map has no marker covariance."
            if records.markers
            else "The log has no map (/slam/map):\nno marker position uncertainty to show."
        )
    )
    save(
        plots.markers_figure(
            records.markers,
            records.sigma,
            t0_ns=t0,
            title=f"{name}: marker position uncertainty (1-σ, from the map's covariance)",
            note=note,
        ),
        "markers.png",
    )
    if records.control is not None:
        save(
            plots.control_figure(
                records.control,
                records.handoffs,
                t0_ns=t0,
                title=f"{name}: the controller's error (target minus marker, camera frame)",
            ),
            "control.png",
        )
    else:
        notes.append("no controller log (/control/status): no control.png")
    video = None
    if args.no_video:
        pass
    elif not len(records.video_stamps_ns):
        notes.append("the log has no /tello/video: no MP4")
    else:
        from tellonav.tools.report_video import PathOverlay, write_video

        detect = None if records.detections else _detector(args, metadata, course)
        # without an estimate the truth is the path that grows
        overlay = (
            PathOverlay(est_traj, truth_stamps, truth_world, "SLAM estimate")
            if est_traj is not None
            else PathOverlay(_on_log_clock(truth_traj, truth_stamps), None, None, "truth")
        )
        video = write_video(
            inputs.main,
            out / "flight.mp4",
            records,
            overlay,
            markers,
            t0_ns=t0,
            detect=detect,
            title=f"{name}: path (world frame, orthographic)",
        )
        written.append("flight.mp4")
    summary = build_summary(args, inputs, records, estimate, truth, ev, heading, video, span, markers, notes)
    summary["files"] = [*written, "summary.json", "summary.md"]
    from tellonav.tools.report import dumps_summary

    (out / "summary.json").write_text(dumps_summary(summary))
    (out / "summary.md").write_text(summary_markdown(summary))
    for line in summary_markdown(summary).splitlines():
        if line.startswith(("- ", "# ")):
            print(line.lstrip("# "))
    print(f"report: {out} ({', '.join(summary['files'])})")
    return 0


def build_summary(
    args: argparse.Namespace,
    inputs: Inputs,
    records: Any,
    estimate: Loaded | None,
    truth: Loaded | None,
    ev: Any,
    heading: np.ndarray | None,
    video: Any,
    span: tuple[int, int],
    markers: Any,
    notes: list[str],
) -> dict[str, Any]:
    from tellonav.tools.eval_cli import report as eval_report
    from tellonav.tools.report import marker_table

    control = records.control_summary
    summary: dict[str, Any] = {
        "log": str(args.log),
        "logs": [str(p) for p in (inputs.main, inputs.control, inputs.truth_csv) if p is not None],
        "span_s": (span[1] - span[0]) / NS_PER_S,
        "flight_time_s": None if control is None else control.get("flight_time_s"),
        "controller": None if control is None else {k: control.get(k) for k in ("completed", "ended", "visited")},
        "handoffs": [
            {"t_s": (h.stamp_ns - span[0]) / NS_PER_S, "marker_id": h.marker_id, "kind": h.kind}
            for h in records.handoffs
        ],
        "estimate_poses": None if estimate is None else len(estimate.trajectory),
        "truth": None if truth is None else {"source": truth.trajectory.source, "kind": truth.kind},
        "evaluation": None if ev is None or estimate is None or truth is None else eval_report(ev, estimate, truth),
        "heading_error_deg": None
        if heading is None
        else {
            "rmse": float(np.degrees(np.sqrt(np.mean(heading**2)))),
            "max": float(np.degrees(np.max(np.abs(heading)))),
        },
        "markers": marker_table(markers),
        "map_has_covariance": records.map_has_covariance,
        "video": None
        if video is None
        else {
            "frames": video.frames,
            "duration_s": video.duration_s,
            "fps": video.fps,
            "codec": video.codec,
            "size_px": list(video.size),
            "detections_from": video.detections_from,
        },
        "notes": notes,
    }
    return summary


def _cm(v: float | None) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{100 * v:.1f} cm"


def summary_markdown(s: dict[str, Any]) -> str:
    """The summary for a reader: flight, ATE, hand-offs, markers, files, notes."""
    lines = [f"# Flight report: {s['log']}", ""]
    flight = f"{s['flight_time_s']:.1f} s" if s["flight_time_s"] is not None else "– (no controller summary)"
    lines.append(f"- flight time (controller): {flight}; the log spans {s['span_s']:.1f} s")
    if s["controller"] is not None:
        c = s["controller"]
        lines.append(f"- controller: completed {c['completed']}, ended {c['ended']}, visited {c['visited']}")
    ev = s["evaluation"]
    if ev is not None:
        ate = ev["ate"]
        lines.append(
            f"- ATE against {s['truth']['source']}: RMSE {_cm(ate['rmse_m'])}, median {_cm(ate['median_m'])}, "
            f"max {_cm(ate['max_m'])} over {ev['matched']} poses (offset {ev['offset_s']:.3f} s, align {ev['align']})"
        )
        h = s["heading_error_deg"]
        lines.append(f"- heading error: RMSE {h['rmse']:.2f}°, max {h['max']:.2f}°")
    elif s["truth"] is None:
        lines.append("- ATE: none (no truth to compare with: give --truth)")
    elif s["estimate_poses"] is None:
        lines.append("- ATE: none (no SLAM estimate, /slam/world_T_body, to compare with the truth)")
    else:
        lines.append("- ATE: none (the estimate and the truth could not be compared: see the notes)")
    if s["video"] is not None:
        v = s["video"]
        lines.append(
            f"- video: {v['frames']} frames, {v['duration_s']:.2f} s at {v['fps']:.2f} frames/s ({v['codec']}, "
            f"{v['size_px'][0]}x{v['size_px'][1]}), detections from the {v['detections_from']}"
        )
    if s["handoffs"]:
        events = [f"{h['t_s']:.1f} s " + ("→ " if h["kind"] == "handoff" else "end at ") + str(h["marker_id"])
                  for h in s["handoffs"]]  # fmt: skip
        lines.append("- hand-offs: " + ", ".join(events))
    lines += ["", "| marker | x (m) | y (m) | z (m) | σ x, y, z (mm) |", "|---|---|---|---|---|"]
    for k in s["markers"]:
        sigma = "–" if k["sigma_m"] is None else ", ".join(f"{1000 * v:.1f}" for v in k["sigma_m"])
        x, y, z = (round(v, 3) + 0.0 for v in k["position_m"])  # + 0.0: no "-0.000"
        lines.append(f"| {k['id']} | {x:.3f} | {y:.3f} | {z:.3f} | {sigma} |")
    lines += ["", "Files: " + ", ".join(s["files"])]
    if s["notes"]:
        lines += ["", "Notes:", *[f"- {n}" for n in s["notes"]]]
    return "\n".join(lines) + "\n"


__all__ = ["Inputs", "build_summary", "find_inputs", "register", "run", "summary_markdown"]
