"""The issue's late-reply sequence against the simulator: with 30 % of replies 1.5 s late, ``command``
times out, its retry is answered, and the first attempt's late ``ok`` arrives while ``takeoff`` is in
flight. ``takeoff()`` must return only when the drone is airborne, and the next move must not be refused."""

from __future__ import annotations

import contextlib

import pytest
from conftest import REPO, free_udp_port

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.errors import TelloTimeout
from tellonav.sim.faults import FaultConfig
from tellonav.sim.server import SimConfig, SimServer
from tellonav.tello.link import Tello, TelloConfig

COURSE = load_course(REPO / "config/courses/thesis1.yaml")
CAMERA = load_camera(REPO / "config/cameras/tello.yaml")


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_takeoff_returns_only_once_airborne_whatever_reply_comes_late(seed):
    faults = FaultConfig(seed=seed, reply_late_prob=0.3, reply_late_ms=1500.0)
    state_port, video_port = free_udp_port("127.0.0.42"), free_udp_port("127.0.0.42")
    config = SimConfig(
        address="127.0.0.42",
        cmd_port=0,
        state_port=state_port,
        video_port=video_port,
        faults=faults,
        video=False,
        time_scale=2.0,
    )
    with SimServer(COURSE, CAMERA, config) as sim:
        tc = TelloConfig(
            drone_ip="127.0.0.42",
            drone_cmd_port=sim.cmd_port,
            state_port=state_port,
            video_port=video_port,
            query_timeout_s=1.0,
            retries=3,
        )
        with Tello(tc) as tello:
            tello.connect()
            tello.takeoff()
            assert sim.with_drone(lambda d: d.flying) and sim.ground_truth().world_T_body.t[2] > 0.5
            # accepted (not "error Motor stop": the drone flies); a late ok is a timeout, never a resend
            with contextlib.suppress(TelloTimeout):
                tello.move_up(0.3)
            tello.land()
            assert not sim.with_drone(lambda d: d.flying)
