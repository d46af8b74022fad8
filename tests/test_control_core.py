"""The controller core's flight: take-off rules, the climb, hand input, emergency, landing by itself, stop."""

from __future__ import annotations

import dataclasses

from conftest import REPO

from control.config import ControlConfig
from control.controller import (
    CommandResult,
    ControlInputs,
    Controller,
    FlightCommand,
    OperatorKey,
    Phase,
    StateInput,
)
from control.events import EventKind
from control.law import Sticks
from control.targets import load_target_table
from tellonav.camera import load_camera
from tellonav.messages import TelloState

S = 1_000_000_000
CAM = load_camera(REPO / "config/cameras/tello.yaml")
TABLE = load_target_table(REPO / "config/targets/thesis.yaml")


def state(t_s: float, height_m: float = 0.0, battery: float = 0.8, motor_s: float = 0.0) -> StateInput:
    s = TelloState(int(t_s * S), "1.3", roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, velocity_mps=(0.0, 0.0, 0.0),
                   accel_mps2=(0.0, 0.0, 9.81), tof_m=max(0.1, height_m), height_m=height_m, baro_m=100.0,
                   battery_frac=battery, flight_time_s=motor_s, temp_low_c=50.0, temp_high_c=53.0)  # fmt: skip
    return StateInput(s, int(t_s * S))


def step(c: Controller, t_s: float, **kw):  # type: ignore[no-untyped-def]
    kw.setdefault("state", state(t_s))
    kw.setdefault("slam_alive", True)
    return c.step(ControlInputs(int(t_s * S), **kw))


def airborne(autostart: bool = True) -> Controller:
    c = Controller(ControlConfig(), TABLE, CAM, autostart=autostart)
    if autostart:
        assert step(c, 0.0).command is FlightCommand.TAKEOFF
    else:
        assert step(c, 0.0, keys=(OperatorKey.TAKEOFF,)).command is FlightCommand.TAKEOFF
    out = step(c, 5.0, state=state(5.0, 0.8, motor_s=5), result=CommandResult(FlightCommand.TAKEOFF, True))
    assert c.phase is Phase.FLYING and out.sticks is not None
    return c


def test_no_take_off_without_the_slam_service_or_a_state():
    c = Controller(ControlConfig(), TABLE, CAM)
    assert step(c, 0.0, slam_alive=False).command is None
    assert step(c, 0.1, state=None).command is None
    assert step(c, 0.2).command is FlightCommand.TAKEOFF


def test_a_low_battery_refuses_the_take_off_and_ends_the_flight():
    c = Controller(ControlConfig(), TABLE, CAM)
    out = step(c, 0.0, state=state(0.0, battery=0.2))
    assert out.command is None and out.finished
    assert any(e.kind is EventKind.FAILSAFE and "battery" in e.message for e in out.events)
    assert not c.summary(0).completed


def test_after_take_off_it_goes_to_the_start_height_by_the_state():
    c = airborne()
    out = step(c, 5.1, state=state(5.1, 0.8, motor_s=5))
    assert out.status.mode == "climb" and out.sticks is not None and out.sticks.ud < 0  # down to 0.35 m
    step(c, 6.0, state=state(6.0, 0.36, motor_s=6))
    out = step(c, 6.6, state=state(6.6, 0.35, motor_s=6))
    assert not c.flight.climbing and any(e.kind is EventKind.TAKEOFF for e in out.events)


def test_hand_input_overrides_autonomy_and_switches_it_off():
    c = airborne()
    assert c.autonomy
    out = step(c, 5.2, manual=Sticks(fb=40), manual_ns=int(5.2 * S))
    assert out.sticks == Sticks(fb=40) and not c.autonomy
    assert any(e.kind is EventKind.OPERATOR for e in out.events)
    out = step(c, 6.0)  # the key let go 0.8 s ago: hover, autonomy stays off
    assert out.sticks == Sticks() and out.status.mode == "hover"
    step(c, 6.1, keys=(OperatorKey.AUTONOMY,))
    assert c.autonomy


def test_emergency_stops_the_motors_and_ends():
    c = airborne()
    out = step(c, 6.0, keys=(OperatorKey.EMERGENCY,))
    assert out.command is FlightCommand.EMERGENCY and out.finished and out.sticks is None


def test_a_drone_down_with_its_motors_stopped_landed_by_itself():
    c = airborne()
    for k in range(40):  # 4 s on the floor with the motor time frozen at 9 s
        out = step(c, 10.0 + k / 10, state=state(10.0 + k / 10, 0.0, motor_s=9))
        if out.finished:
            break
    assert out.finished and c.phase is Phase.LANDED
    summary = c.summary(int(14 * S))
    assert not summary.completed and any("landed by itself" in f for f in summary.failsafes)


def test_low_flight_is_not_mistaken_for_a_landing():
    c = airborne()
    for k in range(60):  # 6 s at 0.1 m, the motor time still running
        out = step(c, 10.0 + k / 10, state=state(10.0 + k / 10, 0.1, motor_s=10 + k // 10))
    assert not out.finished and c.phase is Phase.FLYING


def test_a_stop_request_lands_then_the_flight_ends():
    c = airborne()
    out = step(c, 7.0, stop="SIGTERM")
    assert out.command is FlightCommand.LAND and c.phase is Phase.LANDING
    out = step(c, 9.0, state=state(9.0, 0.0, motor_s=9), result=CommandResult(FlightCommand.LAND, True))
    assert out.finished and c.phase is Phase.LANDED
    s = c.summary(int(9 * S))
    assert not s.completed and "SIGTERM" in s.ended and s.flight_time_s == 4.0


def test_teleop_flight_waits_for_keys_and_can_land_and_take_off_again():
    c = Controller(ControlConfig(), TABLE, CAM, autostart=False)
    assert step(c, 0.0).command is None and step(c, 1.0).command is None
    c = airborne(autostart=False)
    assert not c.autonomy
    out = step(c, 6.0, keys=(OperatorKey.LAND,))
    assert out.command is FlightCommand.LAND
    out = step(c, 8.0, state=state(8.0), result=CommandResult(FlightCommand.LAND, True))
    assert c.phase is Phase.IDLE and not out.finished
    assert step(c, 9.0, keys=(OperatorKey.TAKEOFF,)).command is FlightCommand.TAKEOFF
    assert step(c, 9.1, keys=(OperatorKey.QUIT,)).command is FlightCommand.LAND


def test_a_failed_land_is_sent_again():
    c = airborne()
    step(c, 7.0, keys=(OperatorKey.LAND,))
    out = step(c, 9.0, state=state(9.0, 0.3, motor_s=9), result=CommandResult(FlightCommand.LAND, False, "timeout"))
    assert out.command is FlightCommand.LAND
    assert dataclasses.replace(c.flight).land_attempts == 2
