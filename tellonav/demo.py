"""``tellonav demo``: the whole system on the simulator, as a newcomer first sees it (``make demo``).

``tellonav fly`` on the thesis's course 2: the simulated Tello, the SLAM service and the controller as
three processes; the controller takes off, flies from marker 1 to the end marker 50 through the thesis's
PID and target table on the SLAM pose alone, and lands. Then the map the SLAM built is printed against
the course (the truth, which the controller never saw) and the logs are named.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tellonav.cliargs import add_command, default_log_dir
from tellonav.course import Course, load_course
from tellonav.procs import REPO


def register(subparsers: argparse._SubParsersAction) -> None:
    from tellonav.fly import add_fly_arguments

    p = add_command(subparsers, "demo", run,
                    "fly thesis course 2 on the simulator with live SLAM and the controller (what `make demo` runs)")
    add_fly_arguments(p)
    p.set_defaults(course=str(REPO / "config/courses/thesis2.yaml"))
    for action in p._actions:
        if action.dest == "course":
            action.required = False


def run(args: argparse.Namespace) -> int:
    from tellonav import fly

    course = load_course(args.course)
    print(
        f"demo: flying {course.name!r} ({len(course.markers)} markers, {' '.join(map(str, course.ids))}) with the "
        "simulator, the SLAM service and the controller as three processes",
        flush=True,
    )
    if not args.log_dir:
        args.log_dir = str(default_log_dir("demo", args.name))
    rc = fly.run(args)
    slam_log = Path(args.log_dir) / "slam.mcap"
    if slam_log.exists():
        _print_map(course, slam_log)
    print(f"demo: inspect the logs with: tellonav log info {slam_log}", flush=True)
    return rc


def _last_map(slam_log: Path):  # -> MapEstimate | None
    from slam import wire
    from tellonav.log.reader import open_log

    last = None
    with open_log(slam_log) as log:
        for m in log.messages("/slam/map"):
            last = m.payload
    if last is None:
        return None
    import json

    return wire.decode_map(json.dumps(last).encode())


def _print_map(course: Course, slam_log: Path) -> None:
    m = _last_map(slam_log)
    if m is None:
        print("demo: the SLAM service built no map", flush=True)
        return
    print(f"demo: the map has {len(m.markers)} of the course's {len(course.markers)} markers (truth: the course file)")
    print("demo:    id   x (m)   y (m)   z (m)   error (cm)")
    errors = []
    for k in sorted(m.markers, key=lambda k: course.ids.index(k.marker_id) if k.marker_id in course.ids else 99):
        try:
            truth = course.marker(k.marker_id).world_T_marker
        except KeyError:
            print(f"demo:   {k.marker_id:3d}  (not in the course)")
            continue
        e = 100 * float(np.linalg.norm(k.world_T_marker.t - truth.t))
        errors.append(e)
        x, y, z = k.world_T_marker.t
        print(f"demo:   {k.marker_id:3d}  {x:+.3f}  {y:+.3f}  {z:+.3f}   {e:5.1f}")
    if errors:
        print(f"demo: marker error median {np.median(errors):.1f} cm, max {max(errors):.1f} cm", flush=True)
