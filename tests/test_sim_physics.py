"""The simulated body: rc lag and top speeds, height hold, floor and room, tilt, SDK moves, emergency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tellonav.course import Room
from tellonav.geometry import Transform
from tellonav.sim.physics import FlightMode, FlightPhysics, PhysicsParams

ROOM = Room((-5.0, -5.0, 0.0), (5.0, 5.0, 3.0))
MS = 1_000_000


def airborne(seed: int = 1, yaw: float = 0.0, params: PhysicsParams | None = None) -> FlightPhysics:
    body = FlightPhysics(ROOM, Transform.from_rpy(0.0, 0.0, yaw, [0.0, 0.0, 0.0]), params, seed=seed)
    dur = body.takeoff()
    body.step(round(dur * 1e9) + 10 * MS)
    assert body.mode == FlightMode.FLYING
    return body


def test_takeoff_rises_to_hover_height_in_a_few_seconds() -> None:
    body = FlightPhysics(ROOM, Transform.identity(), seed=3)
    dur = body.takeoff()
    assert 3.0 <= dur <= 5.0
    s = body.step(500 * MS)
    assert s.height_above_floor_m < 0.01 and s.motors_on  # still spinning up on the floor
    body.step(round(dur * 1e9) - 500 * MS - 10 * MS)
    assert not body.action_done
    s = body.step(20 * MS)
    assert body.action_done and s.mode == FlightMode.FLYING
    assert s.height_above_floor_m == pytest.approx(0.8, abs=0.03)


def test_rc_forward_follows_first_order_lag_to_top_speed() -> None:
    body = airborne(yaw=math.pi / 2)  # facing world +y
    body.set_rc(0, 100, 0, 0)
    p = body.params
    s = body.step(round(p.tau_xy_s * 1e9))
    # After one time constant the speed is 1 - 1/e of the top speed.
    assert s.velocity_world_mps[1] == pytest.approx(p.max_speed_xy_mps * (1 - math.exp(-1)), rel=0.05)
    speeds = [body.step(50 * MS).velocity_world_mps[1] for _ in range(60)]
    assert max(speeds) <= p.max_speed_xy_mps + 1e-9
    assert speeds[-1] == pytest.approx(p.max_speed_xy_mps, rel=0.01)
    assert abs(s.velocity_world_mps[0]) < 1e-9  # no sideways component


def test_rc_right_and_yaw_follow_tello_senses() -> None:
    body = airborne()  # facing world +x, left is +y
    body.set_rc(100, 0, 0, 0)  # lr > 0: right
    s = body.step(3000 * MS)
    assert s.velocity_world_mps[1] < -0.9
    body.set_rc(0, 0, 0, 100)  # yaw > 0: clockwise, i.e. negative forward-left-up yaw rate
    s = body.step(2000 * MS)
    assert s.yaw_rate_rad_s == pytest.approx(-math.radians(100.0), rel=0.02)


def test_height_holds_when_ud_is_zero() -> None:
    body = airborne()
    body.set_rc(0, 0, 60, 0)
    s = body.step(1500 * MS)
    assert s.velocity_world_mps[2] > 0.35
    body.set_rc(0, 0, 0, 0)
    s0 = body.step(2000 * MS)
    heights = [body.step(100 * MS).world_T_body.t[2] for _ in range(100)]  # 10 s of hover
    assert max(heights) - min(heights) < 0.04  # wobble only, no drift
    assert abs(np.mean(heights) - s0.world_T_body.t[2]) < 0.02


def test_never_below_the_floor_and_stays_in_the_room() -> None:
    body = airborne()
    body.set_rc(0, 0, -100, 0)
    s = body.step(5000 * MS)
    assert s.world_T_body.t[2] >= ROOM.floor_z_m
    assert s.height_above_floor_m >= body.params.min_flying_height_m - 0.02
    body.set_rc(0, 100, 100, 0)  # full speed into the +x wall and the ceiling
    s = body.step(15000 * MS)
    assert s.world_T_body.t[0] <= ROOM.max_m[0]
    assert s.world_T_body.t[2] <= ROOM.max_m[2]
    assert s.world_T_body.t[0] > ROOM.max_m[0] - 0.2


def test_pitch_follows_acceleration_nose_down_forward() -> None:
    body = airborne()
    body.set_rc(0, 100, 0, 0)
    s = body.step(200 * MS)  # strongest acceleration
    assert math.radians(3.0) < s.pitch_rad < math.radians(16.0)
    s = body.step(4000 * MS)  # cruising: only the drag tilt is left
    assert 0.0 < s.pitch_rad < math.radians(6.0)
    body.set_rc(0, -100, 0, 0)
    s = body.step(200 * MS)  # braking: nose up
    assert s.pitch_rad < -math.radians(3.0)


def test_emergency_drops_to_the_floor() -> None:
    body = airborne()
    body.emergency()
    assert body.mode == FlightMode.FALLING
    s = body.step(200 * MS)
    assert not s.motors_on and s.velocity_world_mps[2] < -1.0
    s = body.step(600 * MS)  # 0.8 m of free fall takes 0.4 s
    assert s.mode == FlightMode.LANDED
    assert s.world_T_body.t[2] == pytest.approx(ROOM.floor_z_m)


def test_sdk_moves_are_profiled_and_end_at_the_target() -> None:
    body = airborne(yaw=math.pi / 2)
    start = body.state().world_T_body.t.copy()
    dur = body.move((1.0, 0.0, 0.0), 1.0)  # forward 100 at speed 100
    assert 2.0 < dur < 4.0
    mid = body.step(round(dur * 1e9 / 2))
    assert 0.3 < mid.velocity_world_mps[1] <= 1.0
    body.step(round(dur * 1e9 / 2) + 10 * MS)
    end = body.state().world_T_body.t
    assert body.action_done
    assert end[1] - start[1] == pytest.approx(1.0, abs=0.04)
    assert abs(end[0] - start[0]) < 0.04
    dur = body.rotate(-math.pi / 2)  # cw 90
    assert 1.0 < dur < 3.0
    s = body.step(round(dur * 1e9) + 10 * MS)
    assert s.yaw_rad == pytest.approx(0.0, abs=math.radians(1.5))


def test_land_takes_about_three_seconds() -> None:
    body = airborne()
    dur = body.land()
    assert 2.0 <= dur <= 4.0
    s = body.step(round(dur * 1e9) + 10 * MS)
    assert s.mode == FlightMode.LANDED and s.world_T_body.t[2] == pytest.approx(0.0)


def test_deterministic_for_a_seed_and_independent_of_step_size() -> None:
    def fly(seed: int, step_ms: int) -> np.ndarray:
        body = airborne(seed)
        body.set_rc(30, 50, 10, -20)
        for _ in range(3000 // step_ms):
            body.step(step_ms * MS)
        return body.state().world_T_body.matrix()

    a, b = fly(5, 10), fly(5, 10)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(fly(5, 50), a, atol=2e-3)  # step size barely matters
    assert np.abs(fly(6, 10) - a).max() > 1e-4  # another seed wobbles differently
