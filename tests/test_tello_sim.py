"""The driver against the real simulator (tellonav.sim) over loopback: two drones, video, flight, faults."""

from __future__ import annotations

import time

import pytest
from conftest import REPO, free_udp_port

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.errors import TelloTimeout
from tellonav.sim import server as sim_server
from tellonav.tello.link import Tello, TelloConfig


def _sim(address: str, **kw) -> sim_server.SimServer:
    course = load_course(REPO / "config" / "courses" / "thesis1.yaml")
    camera = load_camera(REPO / "config" / "cameras" / "tello.yaml")
    return sim_server.SimServer(course, camera, sim_server.SimConfig(address=address, cmd_port=0, **kw))


def _config(sim: sim_server.SimServer, state_port: int, video_port: int, **kw) -> TelloConfig:
    base = dict(
        drone_ip=sim.config.address, drone_cmd_port=sim.cmd_port, local_ip="127.0.0.1", local_cmd_port=0,
        state_port=state_port, video_port=video_port, query_timeout_s=0.5, command_timeout_s=7.0,
    )  # fmt: skip
    return TelloConfig(**{**base, **kw})


def test_two_simulated_drones_video_and_a_short_flight() -> None:
    ports = [free_udp_port() for _ in range(4)]
    with (
        _sim("127.0.0.2", state_port=ports[0], video_port=ports[1], time_scale=4.0) as sim_a,
        _sim("127.0.0.3", state_port=ports[2], video_port=ports[3], video=False) as sim_b,
        Tello(_config(sim_a, ports[0], ports[1])) as a,
        Tello(_config(sim_b, ports[2], ports[3])) as b,
    ):
        sa, sb = a.connect(), b.connect()
        assert sa.sdk in ("1.3", "2.0") and sb.sdk in ("1.3", "2.0")
        assert 0.0 < a.query_battery() <= 1.0 and 0.0 < b.query_battery() <= 1.0
        a.streamon()
        frame = a.frames.wait_frame(-1, timeout_s=20.0)
        assert frame is not None and frame.image.shape == (720, 960, 3)
        assert a.frames.stats().reassembler.synced and a.frames.stats().decoder.errors == 0
        a.takeoff()
        h0 = a.state.height_m
        assert h0 > 0.3
        a.set_rc(0.0, 0.0, 0.6, 0.0)  # climb
        time.sleep(0.6)
        a.set_rc(0.0, 0.0, 0.0, 0.0)
        time.sleep(0.3)
        assert a.state.height_m > h0 + 0.1
        assert b.state.height_m == pytest.approx(0.0, abs=0.05)  # B never left the ground
        a.land()
        a.check()
        b.check()
        assert b.frames.stats().packets == 0  # B has no video and A's never reached B's port
        sim_a.check()
        sim_b.check()


def test_simulator_faults_late_doubled_lost_replies_and_stray_packets() -> None:
    faults = sim_server.FaultConfig(
        seed=3, reply_loss=0.15, reply_late_prob=0.15, reply_late_ms=400.0, reply_double_prob=0.3,
        stray_state_prob=0.3,
    )  # fmt: skip
    state_port, video_port = free_udp_port(), free_udp_port()
    with (
        _sim("127.0.0.2", state_port=state_port, video_port=video_port, video=False, faults=faults) as sim,
        Tello(_config(sim, state_port, video_port, query_timeout_s=0.25, retries=10)) as t,
    ):
        t.connect()
        answers = []
        for _ in range(15):
            answers.append(t.query_battery())  # a late or doubled "ok"/value never shifts the answers
            assert 0.0 < answers[-1] <= 1.0
        timeouts = 0
        for _ in range(6):
            try:
                t.send("speed 50")  # repeat-safe: retried under loss
            except TelloTimeout:
                timeouts += 1
        assert timeouts == 0
        time.sleep(0.5)
        st = t.state_receiver.stats()
        assert st.parsed > 0 and st.rejected.get("binary", 0) > 0  # stray 0xCC packets counted, not fatal
        cs = t.channel.stats()
        assert cs.late_discarded + cs.stale_discarded > 0 and cs.retries > 0
        t.check()
