"""The example paths keep markers in the Tello camera's view when flown through the simulator's physics
(markers projected along the flown path), and the waypoint format fails with located errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.errors import ConfigError
from tellonav.geometry import Transform
from tellonav.sim.flightplan import (
    Reference,
    TrackingGains,
    load_flight_plan,
    track,
    visible_markers,
)
from tellonav.sim.scripted import CommandEvent, FrameEvent, ScriptedFlight, StateEvent


@pytest.mark.parametrize(
    ("name", "min_one", "min_two"),
    [
        ("u9", 0.97, 0.65),
        ("rect13", 0.97, 0.7),
        ("loop16", 0.97, 0.75),
        ("corridor30", 0.97, 0.55),
        ("walls", 0.95, 0.9),
    ],
)
def test_example_path_keeps_markers_in_view(name: str, min_one: float, min_two: float) -> None:
    course = load_course(REPO / f"config/courses/{name}.yaml")
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    plan = load_flight_plan(REPO / f"config/paths/{name}.yaml")
    flight = ScriptedFlight(course, plan)
    frames = []
    commands = []
    for e in flight.events():
        if isinstance(e, FrameEvent):
            frames.append(e)
        elif isinstance(e, CommandEvent) and not e.record.command.startswith("rc "):
            commands.append((e.record.command, e.record.reply))
    assert [c for c, _ in commands] == ["command", "streamon", "takeoff", "land"]
    assert all(r == "ok" for _, r in commands)
    floor = course.room.floor_z_m
    lo, hi = np.array(course.room.min_m), np.array(course.room.max_m)
    flown = np.array([f.world_T_body.t for f in frames])
    assert np.all(flown >= lo - 1e-9) and np.all(flown <= hi + 1e-9)
    # cruise: at the path's height (the first waypoint's) give or take 10 cm, sampled at 10 Hz
    cruise_z = plan.waypoints[0].position_m[2]
    cruising = [f for f in frames[::3] if abs(f.world_T_body.t[2] - cruise_z) < 0.1]
    assert len(cruising) > 200
    counts = np.array([len(visible_markers(course, camera, f.world_T_body)) for f in cruising])
    assert (counts >= 1).mean() >= min_one
    assert (counts >= 2).mean() >= min_two
    # it ends on the floor below the last waypoint
    end = frames[-1].world_T_body.t
    last = np.array(plan.waypoints[-1].position_m)
    assert np.linalg.norm(end[:2] - last[:2]) < 0.1 and end[2] == pytest.approx(floor, abs=1e-6)
    # every marker of the course was in view at some time
    seen: set[int] = set()
    for f in frames[::3]:
        seen.update(visible_markers(course, camera, f.world_T_body))
    assert seen == set(course.ids)


def test_same_seed_same_flight_other_seed_other_wobble() -> None:
    course = load_course(REPO / "config/courses/rect13.yaml")
    plan = load_flight_plan(REPO / "config/paths/rect13.yaml")
    from tellonav.sim.drone import DroneConfig

    def run(seed: int) -> list[bytes]:
        out = []
        for e in ScriptedFlight(course, plan, DroneConfig(seed=seed)).events():
            if isinstance(e, StateEvent):
                out.append(e.raw)
            elif isinstance(e, FrameEvent) and e.index % 30 == 0:
                out.append(e.world_T_body.t.tobytes())
        return out

    a, b, c = run(4), run(4), run(5)
    assert a == b
    assert a != c


def test_tracking_law_signs() -> None:
    """A body east of its reference, facing north, must fly left (west) and turn the right way."""
    plan = load_flight_plan(REPO / "config/paths/corridor30.yaml")
    ref = Reference(plan, np.array([0.0, -1.2, 0.4]), math.pi / 2).sample(0.0)
    gains = TrackingGains()
    body = Transform.from_rpy(0.0, 0.0, math.pi / 2, [0.5, -1.2, 0.4])  # 0.5 m east, facing +y (north)
    sticks = track(ref, body, gains)
    assert sticks.lr < 0 and sticks.ud == 0 and sticks.yaw == 0  # lr > 0 is right: east of it, go left
    turned = Transform.from_rpy(0.0, 0.0, math.pi / 2 - 0.3, [0.0, -1.2, 0.5])  # yawed clockwise, too high
    sticks = track(ref, turned, gains)
    assert sticks.yaw < 0 and sticks.ud < 0  # turn counter-clockwise (rc yaw > 0 is clockwise), descend


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("format: tellonav-path/2\nwaypoints: [{position_m: [0, 0, 1]}]\n", ":1: format: expected"),
        ("waypoints:\n  - {position_m: [0, 0]}\n", ":2: waypoints[0].position_m: expected 3 numbers"),
        (
            "waypoints:\n  - {position_m: [0, 0, 1]}\n  - {position_m: [0, 0, 1], hold_s: -1}\n",
            ":3: waypoints[1].hold_s",
        ),
        ("speed_mps: 0\nwaypoints:\n  - {position_m: [0, 0, 1]}\n", ":1: speed_mps: must be > 0"),
        ("waypoints: []\n", "a path needs at least one waypoint"),
    ],
)
def test_bad_waypoint_files_name_file_line_and_field(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "p.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_flight_plan(p)
    assert str(e.value).startswith(str(p))
    assert message in str(e.value)


def test_waypoint_outside_the_room_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "p.yaml"
    p.write_text("waypoints:\n  - {position_m: [0, 50, 0.4]}\n")
    course = load_course(REPO / "config/courses/rect13.yaml")
    with pytest.raises(ConfigError, match=r"waypoints\[0\].*outside the room"):
        ScriptedFlight(course, load_flight_plan(p))
