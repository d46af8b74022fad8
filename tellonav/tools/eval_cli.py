"""``tellonav eval ESTIMATE TRUTH``: an estimated trajectory against the truth (ATE, RPE, time offset).

The edge of :mod:`tellonav.tools.evaluation`: reads the two files (a TUM file, a flight log, a ``tellonav sim
--truth-csv`` file or, for the truth, an OptiTrack Motive CSV export, told apart by their contents), runs
the comparison, prints it (or ``--json``) and draws ``--plot``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tellonav.cliargs import add_command, finite_float
from tellonav.errors import ConfigError, InputError
from tellonav.tools.evaluation import ALIGNMENTS, EvalConfig, Evaluation, Stats, evaluate
from tellonav.tools.trajectory import (
    SIM_TRUTH_TOPIC,
    SLAM_BODY_TOPIC,
    SLAM_MAP_TOPIC,
    Trajectory,
    parse_truth_csv,
    parse_tum,
    trajectory_from_messages,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
MAX_DT_S = finite_float(0, 10, "s", lo_open=True)
OFFSET_S = finite_float(-1e7, 1e7, "s")
WINDOW_S = finite_float(0, 1e6, "s", lo_open=True)
RPE_DELTA_M = finite_float(0, 1000, "m", lo_open=True)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers, "eval", run, "an estimated trajectory against the truth: ATE, RPE, time offset, plot",
        "Compare ESTIMATE with TRUTH: absolute trajectory error (ATE) and relative pose error (RPE), in the truth's "
        "frame, after the time offset and the alignment you choose. Each is a TUM file (stamp x y z qx qy qz qw), "
        "a flight log (.mcap: its /slam/world_T_body, or for TRUTH its /sim/ground_truth when it has one), a "
        "`tellonav sim --truth-csv` file, or, for TRUTH, an OptiTrack Motive CSV export (Y-up, Euler XYZ "
        "degrees; expressed z-up, or in --truth-frame-body's mean frame). Truth time = estimate time + offset.",
    )  # fmt: skip
    p.add_argument("estimate", metavar="ESTIMATE", help="the estimated trajectory")
    p.add_argument("truth", metavar="TRUTH", help="the true trajectory")
    p.add_argument(
        "--estimate-topic", metavar="TOPIC", help=f"ESTIMATE's pose topic, a log (default {SLAM_BODY_TOPIC})"
    )
    p.add_argument(
        "--truth-topic",
        metavar="TOPIC",
        help=f"TRUTH's pose topic, a log (default {SIM_TRUTH_TOPIC} if it has it, else {SLAM_BODY_TOPIC})",
    )
    add_comparison_arguments(p)
    p.add_argument("--plot", metavar="OUT.png", help="draw estimate and truth from above and the error over time")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")


def add_comparison_arguments(p: argparse.ArgumentParser) -> None:
    """The options of how an estimate is compared with its truth (a Motive TRUTH's body and frame, the time
    offset and its search, the alignment, the association tolerance, the RPE's delta): ``tellonav eval``'s,
    also ``tellonav report``'s. :func:`eval_config` reads them."""
    p.add_argument("--truth-body", metavar="NAME", help="the rigid body of a Motive TRUTH (default: its only one)")
    p.add_argument(
        "--truth-frame-body",
        metavar="NAME",
        help="express a Motive TRUTH in this rigid body's mean frame (the thesis: Drone_marker_cs, "
        "on marker 1); default: Motive's space turned z-up",
    )
    p.add_argument(
        "--offset",
        type=OFFSET_S,
        default=0.0,
        metavar="S",
        help="truth time = estimate time + S (with --find-offset: the centre of --offset-window), "
        f"{OFFSET_S.range}, default 0",
    )
    p.add_argument(
        "--find-offset",
        action="store_true",
        help="search the offset that minimises the position RMSE (coarse 0.1 s, then 2 ms)",
    )
    p.add_argument(
        "--offset-window",
        type=WINDOW_S,
        metavar="S",
        help="search only within S of --offset (default: every offset at which half the estimate "
        f"overlaps the truth), {WINDOW_S.range}",
    )
    p.add_argument(
        "--offset-align",
        choices=ALIGNMENTS,
        default=None,
        help="the alignment inside the offset search (default none: both in one frame; se3/sim3 for "
        "an estimate in a frame of its own)",
    )
    p.add_argument(
        "--align",
        choices=ALIGNMENTS,
        default="none",
        help="move the estimate onto the truth before the metrics: none, se3 (rigid), sim3 (and scale)",
    )
    p.add_argument(
        "--max-dt",
        type=MAX_DT_S,
        default=0.05,
        metavar="S",
        help="match an estimate pose when the nearest truth pose lies within S and the truth has no gap wider than "
        f"2 S around it, {MAX_DT_S.range}, default 0.05",
    )
    p.add_argument(
        "--rpe-delta",
        type=RPE_DELTA_M,
        default=0.5,
        metavar="M",
        help=f"RPE over M metres of the truth's path, {RPE_DELTA_M.range}, default 0.5",
    )


# ----------------------------------------------------------------------------------- reading the inputs


@dataclass(frozen=True)
class Loaded:
    trajectory: Trajectory
    kind: str  # tum, log, truth-csv, motive
    frame: str


def _read_bytes(path: Path, role: str) -> bytes:
    try:
        return path.read_bytes()
    except IsADirectoryError:
        raise InputError(f"{path}: cannot read the {role}: it is a directory") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read the {role}: {e.strerror or e}") from None


def _log_topics(path: Path) -> dict[str, int]:
    from tellonav.log.reader import open_log

    with open_log(path) as log:
        return {c.topic: c.message_count for c in log.summary().channels}


def _from_log(path: Path, role: str, topic: str | None) -> Loaded:
    from tellonav.log.reader import open_log

    counts = _log_topics(path)
    if topic is None:
        topic = SIM_TRUTH_TOPIC if role == "truth" and counts.get(SIM_TRUTH_TOPIC) else SLAM_BODY_TOPIC
    if not counts.get(topic):
        poses = [t for t in counts if t in (SLAM_BODY_TOPIC, SIM_TRUTH_TOPIC, "/slam/world_T_cam") and counts[t]]
        has = f"its pose topics: {', '.join(poses)}" if poses else "it has no pose topic"
        raise InputError(f"{path}: no messages on {topic} ({has}; choose with --{role}-topic)")
    with open_log(path) as log:
        traj = trajectory_from_messages(log.messages([topic, SLAM_MAP_TOPIC]), topic, str(path))
    return Loaded(traj, "log", "the log's world")


def load(path_text: str, role: str, args: argparse.Namespace) -> Loaded:
    """ESTIMATE or TRUTH (``role``) as a trajectory, its kind told by its contents."""
    path = Path(path_text)
    data = _read_bytes(path, role)
    topic = getattr(args, f"{role}_topic")
    motive_options = [o for o in ("truth_body", "truth_frame_body") if role == "truth" and getattr(args, o)]
    if data.startswith(MCAP_MAGIC):
        if motive_options:
            raise ConfigError(
                f"--{motive_options[0].replace('_', '-')}: TRUTH {path} is a flight log, not a Motive CSV"
            )
        return _from_log(path, role, topic)
    if topic is not None:
        raise ConfigError(f"--{role}-topic: {role.upper()} {path} is not a flight log")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise InputError(f"{path}:{line}: the {role} is not UTF-8 text (a binary file?)") from None
    from tellonav.tools import mocap

    if mocap.looks_like_motive(text):
        if role != "truth":
            raise InputError(f"{path}: a Motive CSV export can only be the TRUTH")
        take = mocap.parse_motive_csv(text, str(path))
        body = mocap.choose_body(take, args.truth_body, args.truth_frame_body)
        traj = mocap.rigid_body_trajectory(take, body, args.truth_frame_body)
        frame = (
            f"{args.truth_frame_body}'s mean frame"
            if args.truth_frame_body
            else "Motive's space turned z-up (x, -Z, Y)"
        )
        return Loaded(traj, "motive", frame)
    if motive_options:
        raise ConfigError(f"--{motive_options[0].replace('_', '-')}: TRUTH {path} is not a Motive CSV export")
    if text.lstrip().startswith("stamp_ns,"):
        return Loaded(parse_truth_csv(text, str(path)), "truth-csv", "the simulator's world")
    return Loaded(parse_tum(text, str(path)), "tum", "the file's frame")


def eval_config(args: argparse.Namespace) -> EvalConfig:
    """The EvalConfig of :func:`add_comparison_arguments`' options."""
    if not args.find_offset:
        for option in ("offset_window", "offset_align"):
            if getattr(args, option) is not None:
                raise ConfigError(f"--{option.replace('_', '-')}: only with --find-offset")
    return EvalConfig(
        align=args.align,
        offset_s=args.offset,
        find_offset=args.find_offset,
        offset_window_s=args.offset_window,
        offset_align=args.offset_align or "none",
        max_dt_s=args.max_dt,
        rpe_delta_m=args.rpe_delta,
    )


def _check_plot_path(path_text: str) -> Path:
    path = Path(path_text)
    if path.suffix.lower() != ".png":
        raise ConfigError(f"--plot: {path} must end in .png")
    if path.is_dir():
        raise ConfigError(f"--plot: {path} is a directory")
    if not path.parent.is_dir():
        raise ConfigError(f"--plot: the folder {path.parent} does not exist")
    return path


# ----------------------------------------------------------------------------------- output


def _stats_text(s: Stats, unit: str, digits: int) -> str:
    return (
        f"rmse {s.rmse:.{digits}f}  mean {s.mean:.{digits}f}  median {s.median:.{digits}f}  "
        f"max {s.max:.{digits}f} {unit}"
    )


def report(ev: Evaluation, estimate: Loaded, truth: Loaded) -> dict[str, Any]:
    """The comparison as one JSON-able object."""
    R = ev.truth_T_estimate.R
    angle_deg = math.degrees(math.acos(max(-1.0, min(1.0, (float(R.trace()) - 1) / 2))))
    search = ev.search
    return {
        "estimate": {
            "source": estimate.trajectory.source,
            "kind": estimate.kind,
            "poses": ev.estimate_poses,
            "notes": list(estimate.trajectory.notes),
        },
        "truth": {
            "source": truth.trajectory.source,
            "kind": truth.kind,
            "poses": ev.truth_poses,
            "notes": list(truth.trajectory.notes),
        },
        "frame": truth.frame,
        "offset_s": ev.offset_s,
        "offset_search": None
        if search is None
        else {
            "offset_s": search.offset_s,
            "rmse_m": search.rmse_m,
            "band_s": list(search.band_s),
            "window_s": list(search.window_s),
            "coarse_step_s": search.coarse_step_s,
            "fine_step_s": search.fine_step_s,
            "evaluations": search.evaluations,
            "align": search.align,
        },
        "matched": ev.matched,
        "max_dt_s": ev.max_dt_s,
        "align": ev.align,
        "alignment": {
            "rotation_deg": angle_deg,
            "translation_m": [float(v) for v in ev.truth_T_estimate.t],
            "scale": ev.scale,
            "truth_T_estimate": ev.truth_T_estimate.matrix().tolist(),
        },
        "ate": {
            **ev.ate.as_dict("m"),
            "per_axis": {
                axis: {"rmse_m": ev.ate_axis_rmse_m[i], "mean_m": ev.ate_axis_mean_m[i]} for i, axis in enumerate("xyz")
            },
            "rotation": ev.ate_rotation.as_dict("deg"),
        },
        "rpe": {
            "delta_m": ev.rpe_delta_m,
            "pairs": 0 if ev.rpe_translation is None else ev.rpe_translation.count,
            "over": ev.rpe_note,
            "translation": None if ev.rpe_translation is None else ev.rpe_translation.as_dict("m"),
            "rotation": None if ev.rpe_rotation is None else ev.rpe_rotation.as_dict("deg"),
        },
    }


def text_lines(ev: Evaluation, estimate: Loaded, truth: Loaded) -> list[str]:
    out = [
        f"estimate: {estimate.trajectory.source}: {ev.estimate_poses} poses over {estimate.trajectory.span_s:.1f} s",
        f"truth:    {truth.trajectory.source}: {ev.truth_poses} poses over {truth.trajectory.span_s:.1f} s",
    ]
    out += [f"  ({note})" for note in (*estimate.trajectory.notes, *truth.trajectory.notes)]
    s = ev.search
    if s is None:
        out.append(f"offset:   {ev.offset_s:g} s (given; truth time = estimate time + offset)")
    else:
        digits = 1 if s.band_s[1] - s.band_s[0] >= 1 else 3
        out.append(
            f"offset:   {ev.offset_s:.3f} s found (truth time = estimate time + offset): the position RMSE "
            f"({'no alignment' if s.align == 'none' else s.align + '-aligned'}) is least there, {s.rmse_m:.4f} m, and "
            f"within 1 % of that from {s.band_s[0]:.{digits}f} to {s.band_s[1]:.{digits}f} s (known no better); "
            f"searched {s.window_s[0]:.1f}..{s.window_s[1]:.1f} s in "
            f"{s.coarse_step_s:g} s steps, refined in {s.fine_step_s * 1000:g} ms steps"
        )
    out.append(
        f"matched:  {ev.matched} of {ev.estimate_poses} estimate poses (the nearest truth pose within "
        f"{ev.max_dt_s:g} s and no gap in the truth wider than {2 * ev.max_dt_s:g} s around; "
        "the truth interpolated at each)"
    )
    frame = f"in {truth.frame}"
    if ev.align == "none":
        out.append(f"align:    none (errors {frame})")
    else:
        t = ev.truth_T_estimate.t
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(ev.truth_T_estimate.R.trace()) - 1) / 2))))
        scale = f", scale {ev.scale:.4f}" if ev.align == "sim3" else ""
        out.append(
            f"align:    {ev.align}: the estimate turned {angle:.2f}° and moved [{t[0]:.3f}, {t[1]:.3f}, "
            f"{t[2]:.3f}] m{scale} onto the truth (errors {frame})"
        )
    axes = "  ".join(
        f"{a} {ev.ate_axis_rmse_m[i]:.3f} (mean {round(ev.ate_axis_mean_m[i], 3) + 0.0:+.3f})"
        for i, a in enumerate("xyz")
    )
    out.append(f"ATE:      position {_stats_text(ev.ate, 'm', 3)}")
    out.append(f"          per axis rmse {axes} m")
    out.append(f"          rotation {_stats_text(ev.ate_rotation, '°', 2)}")
    if ev.rpe_translation is None or ev.rpe_rotation is None:
        out.append(f"RPE:      {ev.rpe_note}")
    else:
        out.append(f"RPE:      {ev.rpe_note}, {ev.rpe_translation.count} pairs:")
        out.append(f"          translation {_stats_text(ev.rpe_translation, 'm', 3)}")
        out.append(f"          rotation {_stats_text(ev.rpe_rotation, '°', 2)}")
    return out


def run(args: argparse.Namespace) -> int:
    plot = _check_plot_path(args.plot) if args.plot else None
    config = eval_config(args)
    estimate = load(args.estimate, "estimate", args)
    truth = load(args.truth, "truth", args)
    ev = evaluate(estimate.trajectory, truth.trajectory, config)
    if plot is not None:
        from tellonav.tools.eval_plot import write_plot

        write_plot(ev, plot, title=f"{Path(args.estimate).name} against {Path(args.truth).name}", frame=truth.frame)
    if args.json:
        print(json.dumps(report(ev, estimate, truth)))
    else:
        print("\n".join(text_lines(ev, estimate, truth)))
        if plot is not None:
            print(f"plot:     {plot}")
    return 0


__all__ = ["Loaded", "add_comparison_arguments", "eval_config", "load", "register", "report", "run", "text_lines"]
