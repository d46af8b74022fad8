"""The live SLAM service as a user runs it: a process publishing over zenoh on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, free_tcp_port, free_udp_port
from rendered import render_walls_log

from slam import wire
from tellonav.bus import BusConfig, open_session
from tellonav.geometry import Transform
from tellonav.log.reader import open_log


def tellonav(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tellonav.cli", *args], cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"}, **kw
    )


def _wait_for_line(proc: subprocess.Popen, text: str, timeout_s: float) -> None:
    """Read the process's output until a line containing ``text`` (it is ready), failing on exit or timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if text in line:
            return
        if not line and proc.poll() is not None:
            raise AssertionError(f"process exited with {proc.returncode} before saying {text!r}")
    raise AssertionError(f"process did not say {text!r} within {timeout_s} s")


@pytest.fixture(scope="module")
def wall_log(tmp_path_factory) -> tuple[Path, list[Transform]]:
    """A short recorded flight past the wall course: rendered, encoded, logged as a live one would be."""
    path = tmp_path_factory.mktemp("replay") / "walls.mcap"
    return path, render_walls_log(path)


def test_replay_publishes_pose_map_health_and_liveliness(wall_log, tmp_path):
    log_path, truths = wall_log
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "estimates.mcap"
    poses: list[wire.PoseMessage] = []
    health: list[wire.Health] = []
    proc = tellonav(
        "slam",
        "--replay",
        str(log_path),
        "--realtime",
        "--origin-mount",
        "wall",
        "--name",
        "r1",
        "--listen",
        endpoint,
        "--log",
        str(out),
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        with open_session(BusConfig(connect=(endpoint,))) as s:
            s.declare_subscriber("tellonav/r1/pose", lambda m: poses.append(wire.decode_pose(m.payload.to_bytes())))
            s.declare_subscriber(
                "tellonav/r1/health", lambda m: health.append(wire.decode_health(m.payload.to_bytes()))
            )
            alive = []
            deadline = time.monotonic() + 60  # start-up imports gtsam and OpenCV
            while not alive and time.monotonic() < deadline:
                alive = [r for r in s.liveliness().get("tellonav/r1/alive/**", timeout=1.0) if r.ok]
            assert alive, "the service declared no liveliness token"
            deadline = time.monotonic() + 30
            # the wall markers 2 and 3 are confirmed on the 11th frame: wait well past it, or the
            # query races the service's next frame
            while len(poses) < 15 and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.1)
            # a late subscriber gets the map at once from the queryable
            maps = [wire.decode_map(r.ok.payload.to_bytes()) for r in s.get("tellonav/r1/map", timeout=5.0) if r.ok]
            assert proc.wait(60) == 0, proc.stderr.read()
            time.sleep(0.5)
            gone = [r for r in s.liveliness().get("tellonav/r1/alive/**", timeout=1.0) if r.ok]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert len(poses) >= 10
    assert maps and {1, 2, 3}.issubset(maps[0].ids)
    # how far the map has come when the query lands depends on timing: check the accuracy of the last
    # one the service wrote
    with open_log(out) as written:
        last_map = [m.payload for m in written.messages(["/slam/map"])][-1]
    m2 = next(m for m in wire.decode_map(json.dumps(last_map).encode()).markers if m.marker_id == 2)
    assert np.linalg.norm(m2.world_T_marker.t - [0.6, 0.0, 0.0]) < 0.03  # course: marker 2 at (0.6, 0, 0)
    # the estimate of the last frames against the rendered truth
    last = poses[-1].estimate
    truth = {1_000_000_000 + i * 33_333_333: t for i, t in enumerate(truths)}[last.stamp_ns]
    assert np.linalg.norm(last.world_T_body.t - truth.t) < 0.05
    assert health and health[-1].status == "stopped" and health[-1].frames >= 10
    assert not gone, "liveliness token still there after the service exited"
    with open_log(out) as written:
        summary = written.summary()
    assert summary.count("/slam/pose") == len(poses) or summary.count("/slam/pose") >= 10
    assert summary.count("/slam/map") >= 1


def test_live_against_simulator_process(tmp_path):
    """`tellonav sim` and `tellonav slam --drone` as processes; the test takes off and reads pose and map."""
    from tellonav.tello.commands import CommandChannel

    ip = "127.0.0.9"
    state_port, video_port, cmd_port = free_udp_port(), free_udp_port(), free_udp_port(ip)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    sim = tellonav(
        "sim",
        "--course",
        "config/courses/walls.yaml",
        "--address",
        ip,
        "--cmd-port",
        str(cmd_port),
        "--state-port",
        str(state_port),
        "--video-port",
        str(video_port),
        "--seed",
        "3",
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    slam = None
    poses: list[wire.PoseMessage] = []
    try:
        _wait_for_line(sim, "serving", 60)
        slam = tellonav(
            "slam",
            "--drone",
            ip,
            "--cmd-port",
            str(cmd_port),
            "--local-ip",
            "127.0.0.1",
            "--local-cmd-port",
            "0",
            "--state-port",
            str(state_port),
            "--video-port",
            str(video_port),
            "--origin-mount",
            "wall",
            "--name",
            "live1",
            "--listen",
            endpoint,
            "--no-log",
            stderr=subprocess.PIPE,
            text=True,
        )
        with open_session(BusConfig(connect=(endpoint,))) as s:
            s.declare_subscriber("tellonav/live1/pose", lambda m: poses.append(wire.decode_pose(m.payload.to_bytes())))
            states = []
            s.declare_subscriber("tellonav/live1/state", lambda m: states.append(m.payload.to_bytes()))
            deadline = time.monotonic() + 60  # start-up imports gtsam and OpenCV, then connects
            while not states and time.monotonic() < deadline and slam.poll() is None:
                time.sleep(0.2)
            assert states, "the service relayed no Tello state"
            ch = CommandChannel(ip, cmd_port, ("127.0.0.1", free_udp_port()))
            try:
                assert ch.send("command") == "ok"
                # on the ground the wall markers are above the camera's view: take off first
                assert ch.send("takeoff", timeout_s=15) == "ok"
                deadline = time.monotonic() + 20
                while len(poses) < 20 and time.monotonic() < deadline and slam.poll() is None:
                    time.sleep(0.2)
                if len(poses) < 20:
                    slam.terminate()
                    raise AssertionError(
                        f"fewer than 20 poses after take-off; slam said: {slam.communicate(timeout=10)[1]}"
                    )
                maps = [
                    wire.decode_map(r.ok.payload.to_bytes()) for r in s.get("tellonav/live1/map", timeout=5.0) if r.ok
                ]
                hover = poses[-1].estimate.world_T_body
                ch.send("land", timeout_s=15)
            finally:
                ch.close()
        # take-off from the course's start (0, -2.6, floor -1) rises ~0.8 m straight up
        assert np.linalg.norm(hover.t[:2] - [0.0, -2.6]) < 0.10
        assert -0.45 < hover.t[2] < 0.05
        assert maps and {1, 2, 3}.issubset(maps[0].ids)
        assert np.linalg.norm(maps[0].marker(3).world_T_marker.t - [-0.6, 0.0, 0.0]) < 0.05
    finally:
        for p in (slam, sim):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
