"""The driver flies the simulator as djitellopy does, and completes a flight under 20 % command loss
without the drone ever receiving a movement twice."""

from __future__ import annotations

import collections
import time

import cv2
import numpy as np
from conftest import REPO, free_udp_port

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.messages import CommandOutcome, CommandRecord, LinkObserver
from tellonav.sim.faults import FaultConfig
from tellonav.sim.server import SimConfig, SimServer
from tellonav.tello.link import Tello, TelloConfig

MOVEMENTS = ("takeoff", "land", "up", "down", "forward", "back", "left", "right", "cw", "ccw", "go", "flip")


class _Exchanges(LinkObserver):
    def __init__(self) -> None:
        self.records: list[CommandRecord] = []

    def on_command(self, record: CommandRecord) -> None:
        self.records.append(record)


def _fly(faults: FaultConfig, video: bool, retries: int = 2) -> tuple[collections.Counter, dict]:
    course = load_course(REPO / "config/courses/walls.yaml")
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    state_port, video_port = free_udp_port(), free_udp_port()
    config = SimConfig(address="127.0.0.6", cmd_port=0, state_port=state_port, video_port=video_port,
                       faults=faults, video=video, time_scale=2.0)
    received: collections.Counter = collections.Counter()
    out: dict = {}
    with SimServer(course, camera, config) as sim:
        handle = sim.drone.handle

        def counting(text: str, stamp_ns: int) -> None:  # what reached the drone, after the faults
            received[text.split()[0] if text.strip() else ""] += 1
            handle(text, stamp_ns)

        sim.drone.handle = counting
        tc = TelloConfig(drone_ip="127.0.0.6", drone_cmd_port=sim.cmd_port, local_ip="127.0.0.1", local_cmd_port=0,
                         state_port=state_port, video_port=video_port, query_timeout_s=0.5, retries=retries)
        exchanges = _Exchanges()
        out["exchanges"] = exchanges.records
        with Tello(tc, observer=exchanges) as tello:
            tello.connect()
            out["battery"] = tello.query_battery()
            if video:
                tello.streamon()
            z0 = sim.ground_truth().world_T_body.t.copy()
            tello.takeoff()
            h_takeoff = tello.state.height_m
            t_end = time.monotonic() + 2.0 / config.time_scale * 2  # two simulated seconds... and a margin
            while time.monotonic() < t_end:
                tello.set_rc(0.0, 0.0, 0.6, 0.0)
                time.sleep(0.05)
            tello.set_rc(0.0, 0.0, 0.0, 0.0)
            time.sleep(0.3)
            out["h_rise_m"] = tello.state.height_m - h_takeoff
            out["truth_rise_m"] = sim.ground_truth().world_T_body.t[2] - z0[2]
            if video:
                frame = tello.frames.wait_frame(-1, timeout_s=10.0)
                out["frame"] = frame
            tello.land()
            out["landed_height_m"] = tello.state.height_m
            tello.check()
        sim.check()
    return received, out


def test_driver_flies_the_simulator_like_djitellopy():
    received, out = _fly(FaultConfig(), video=True)
    assert 0.5 < out["battery"] <= 1.0
    assert out["h_rise_m"] > 0.3, "rc up for two seconds must raise the height in the state"
    assert out["truth_rise_m"] > 0.8, "and move the simulator's truth (take-off plus climb)"
    frame = out["frame"]
    assert frame is not None and frame.image.shape == (720, 960, 3)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_7X7_100))
    _, ids, _ = det.detectMarkers(cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY))
    course_ids = set(load_course(REPO / "config/courses/walls.yaml").ids)
    found = set(np.asarray(ids).reshape(-1).tolist()) if ids is not None else set()
    assert len(found & course_ids) >= 2, found
    assert received["takeoff"] == 1 and received["land"] == 1
    assert out["landed_height_m"] < 0.1


def test_twenty_percent_command_loss_never_repeats_a_movement():
    # 20 % of command datagrams never reach the drone and 20 % of its replies never come back
    faults = FaultConfig(seed=3, command_loss=0.2, reply_loss=0.2)
    received, out = _fly(faults, video=False, retries=8)
    for name in MOVEMENTS:
        assert received[name] <= 1, f"the drone received {received[name]} x {name}"
    assert received["takeoff"] == 1 and received["land"] == 1
    assert out["h_rise_m"] > 0.2  # rc still flies the drone: a lost rc packet is replaced by the next
    assert out["landed_height_m"] < 0.1
    assert received["rc"] > 10
    # the loss really hit the take-off: its exchange timed out, and the state showed it had flown
    takeoffs = [r for r in out["exchanges"] if r.command == "takeoff"]
    assert takeoffs and takeoffs[0].outcome == CommandOutcome.TIMEOUT
