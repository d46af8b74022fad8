"""The simulated Tello's protocol state machine, fed text and time (no sockets, no clock)."""

from __future__ import annotations

import math
import re

import pytest
from conftest import REPO

from tellonav.course import load_course
from tellonav.sim.drone import DroneConfig, SimTello
from tellonav.sim.physics import FlightMode

S = 1_000_000_000
TICK = 20_000_000  # the server's loop is finer; 20 ms is enough for protocol timing


class Link:
    """Drives a SimTello like the server does: text in, time forward, replies out with their stamps."""

    def __init__(self, **config: object) -> None:
        course = load_course(REPO / "config/courses/walls.yaml")
        self.drone = SimTello.from_course(course, DroneConfig(**config))  # type: ignore[arg-type]
        self.t = 0
        self.replies: list[tuple[int, str, str]] = []

    def send(self, text: str) -> None:
        self.drone.handle(text, self.t)

    def run(self, seconds: float) -> list[tuple[int, str, str]]:
        out: list[tuple[int, str, str]] = []
        end = self.t + round(seconds * S)
        while self.t < end:
            self.t = min(end, self.t + TICK)
            out += [(r.due_ns, r.command, r.text) for r in self.drone.advance(self.t)]
        self.replies += out
        return out

    def ask(self, text: str, seconds: float = 0.1) -> str:
        self.send(text)
        got = self.run(seconds)
        assert len(got) == 1, got
        return got[0][2]

    def fly(self) -> None:
        assert self.ask("command") == "ok"
        self.send("takeoff")
        assert [r[2] for r in self.run(6.0)] == ["ok"]


def test_silent_until_command_then_answers() -> None:
    link = Link()
    link.send("battery?")
    link.send("takeoff")
    assert link.run(6.0) == []
    assert link.drone.physics.mode == FlightMode.LANDED
    assert link.ask("command") == "ok"
    assert link.ask("battery?") == "87\r\n"


def test_takeoff_replies_only_when_finished() -> None:
    link = Link()
    link.ask("command")
    sent = link.t
    link.send("takeoff")
    assert link.run(3.0) == []  # still climbing
    (due, cmd, text), = link.run(3.0)
    assert cmd == "takeoff" and text == "ok"
    assert 3.0 <= (due - sent) / S <= 5.0
    assert link.drone.body.height_above_floor_m == pytest.approx(0.8, abs=0.05)
    assert link.ask("takeoff") == "error"  # already flying


def test_rc_gets_no_reply_and_moves_the_body() -> None:
    link = Link()
    link.fly()
    z0 = link.drone.world_T_body.t[2]
    for _ in range(20):
        link.send("rc 0 0 100 0")
        assert link.run(0.1) == []
    assert link.drone.world_T_body.t[2] - z0 > 0.9  # ~0.7 m/s for 2 s after the lag


def test_error_replies() -> None:
    link = Link(sdk="1.3")
    link.ask("command")
    assert link.ask("forward 50") == "error Motor stop"
    assert link.ask("land") == "error Motor stop"
    assert link.ask("forward 5") == "out of range"
    assert link.ask("forward 501") == "out of range"
    assert link.ask("cw 0") == "out of range"
    assert link.ask("speed 200") == "out of range"
    assert link.ask("go 10 10 10 50") == "out of range"
    assert link.ask("forward abc") == "out of range"
    assert link.ask("dance") == "unknown command: dance"
    assert link.ask("sdk?") == "unknown command: sdk?"  # SDK 1.3 has no sdk?
    assert link.ask("stop") == "unknown command: stop"
    link.send("rc 300 0 0 0")  # malformed rc: silently ignored
    assert link.run(0.2) == []


def test_read_commands_answer_with_real_units() -> None:
    link = Link(sdk="2.0", seed=4)
    link.fly()
    patterns = {
        "battery?": r"\d{1,3}", "height?": r"\d+dm", "tof?": r"\d+mm", "time?": r"\d+s",
        "temp?": r"\d+~\d+C", "speed?": r"\d+\.\d", "sdk?": r"20", "sn?": r"0TQZ[0-9A-Z]{10}",
        "attitude?": r"pitch:-?\d+;roll:-?\d+;yaw:-?\d+;", "baro?": r"\d+\.\d+", "wifi?": r"\d+",
        "acceleration?": r"agx:-?\d+\.\d\d;agy:-?\d+\.\d\d;agz:-?\d+\.\d\d;",
    }
    for cmd, pattern in patterns.items():
        reply = link.ask(cmd)
        assert reply.endswith("\r\n")
        assert re.fullmatch(pattern, reply.strip()), (cmd, reply)
    assert link.ask("height?") == "8dm\r\n"
    assert 750 <= int(link.ask("tof?")[:-4]) <= 850
    assert link.ask("speed?") == "100.0\r\n"


def test_auto_land_after_15_s_without_commands() -> None:
    link = Link()
    link.fly()  # the take-off finished ~2 s before this returns
    link.run(12.5)
    assert link.drone.flying and link.drone.physics.mode == FlightMode.FLYING
    link.run(4.0)  # 15 s passed: lands by itself (~2.6 s from 0.8 m)
    assert link.drone.physics.mode == FlightMode.LANDED
    assert link.drone.auto_landed_reason is not None


def test_rc_keeps_it_flying() -> None:
    link = Link()
    link.fly()
    for _ in range(30):
        link.send("rc 0 0 0 0")
        link.run(1.0)
    assert link.drone.physics.mode == FlightMode.FLYING


def test_emergency_stops_motors_at_once() -> None:
    link = Link()
    link.fly()
    link.send("forward 300")
    link.run(0.5)
    link.send("emergency")
    got = link.run(1.0)
    assert [r[2] for r in got] == ["error", "ok"]  # the interrupted move, then emergency
    assert link.drone.physics.mode == FlightMode.LANDED
    assert link.drone.body.height_above_floor_m == pytest.approx(0.0, abs=1e-9)
    assert link.ask("forward 50") == "error Motor stop"


def test_battery_drains_and_low_battery_lands() -> None:
    link = Link(battery_start_pct=60.0)
    link.fly()
    for _ in range(60):
        link.send("rc 0 0 0 0")
        link.run(1.0)
    used = 60.0 - link.drone.battery_pct
    assert 9.0 < used < 12.0  # ~10 % per minute: a 10-minute flight
    low = Link(battery_start_pct=11.0)
    low.fly()  # take-off costs ~0.7 %
    for _ in range(10):
        low.send("rc 0 0 0 0")
        low.run(1.0)
    assert low.drone.physics.mode == FlightMode.LANDED
    assert low.drone.auto_landed_reason == "low battery"
    assert low.ask("takeoff") == "error"


def _fields(text: str) -> dict[str, str]:
    assert text.endswith(";\r\n")
    return dict(kv.split(":", 1) for kv in text.strip().rstrip(";").split(";"))


def test_state_text_uses_tello_conventions() -> None:
    link = Link(sdk="1.3")
    link.ask("command")
    f = _fields(link.drone.state_text(link.t))
    assert list(f)[:3] == ["pitch", "roll", "yaw"] and "mid" not in f
    assert f["tof"] == "10" and f["h"] == "0" and f["time"] == "0" and f["bat"] == "87"
    assert -1030 <= float(f["agz"]) <= -970  # specific force up reads negative z (down axis)
    link.fly()
    link.ask("cw 90", 3.0)
    f = _fields(link.drone.state_text(link.t))
    assert int(f["yaw"]) == pytest.approx(90, abs=2)  # clockwise positive
    assert 75 <= int(f["h"]) <= 85 and 75 <= int(f["tof"]) <= 85
    for _ in range(8):
        link.send("rc 0 100 50 0")  # forward and up
        link.run(0.25)
    f = _fields(link.drone.state_text(link.t))
    assert int(f["vgx"]) >= 7 and int(f["vgz"]) <= -2  # dm/s, z down
    assert int(f["pitch"]) < 0  # nose down while speeding up forward: pitch nose-up + is negative
    assert int(f["time"]) >= 7
    assert "world" not in link.drone.state_text(link.t)


def test_state_text_sdk_20_and_ground_truth_separate() -> None:
    link = Link(sdk="2.0")
    link.ask("command")
    text = link.drone.state_text(link.t)
    assert text.startswith("mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:")
    assert link.ask("moff") == "ok"
    assert link.drone.state_text(link.t).startswith("mid:-2;x:-200;y:-200;z:-200;")
    truth = link.drone.ground_truth()
    assert truth.stamp_ns == link.t
    assert truth.world_T_body.t[2] == pytest.approx(-1.0)  # walls.yaml: the floor is z = -1
    assert math.degrees(truth.world_T_body.rpy()[2]) == pytest.approx(90.0)


def test_deterministic_for_a_seed() -> None:
    def session(seed: int) -> list[str]:
        link = Link(seed=seed)
        link.fly()
        out = []
        for i in range(10):
            link.send(f"rc {i * 5} 20 0 -10")
            link.run(0.1)
            out.append(link.drone.state_text(link.t))
        return out

    assert session(7) == session(7)
    assert session(7) != session(8)
