"""The UDP server: addressing like a real Tello, several drones, time scale, video, failure reporting, CLI."""

from __future__ import annotations

import os
import socket
import time

import av
import cv2
import pytest
from conftest import REPO, free_udp_port, start_tellonav, stop_process

from tellonav.camera import load_camera
from tellonav.cli import build_parser, main
from tellonav.course import load_course
from tellonav.errors import ConfigError, WorkerFailed
from tellonav.messages import GroundTruth, LinkObserver
from tellonav.sim import cli as sim_cli
from tellonav.sim.server import SimConfig, SimServer

COURSE = load_course(REPO / "config/courses/walls.yaml")
CAMERA = load_camera(REPO / "config/cameras/tello.yaml")


def udp(timeout: float = 2.0, addr: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((addr, 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.settimeout(timeout)
    return s


def ask(s: socket.socket, dest: tuple[str, int], text: str) -> tuple[bytes, tuple[str, int]]:
    s.sendto(text.encode(), dest)
    return s.recvfrom(2048)


def test_replies_to_sender_and_state_from_the_drones_own_address() -> None:
    cmd, state = udp(), udp(0.5)
    cfg = SimConfig(address="127.0.0.2", cmd_port=0, state_port=state.getsockname()[1], video=False)
    with SimServer(COURSE, CAMERA, cfg) as sim:
        dest = ("127.0.0.2", sim.cmd_port)
        cmd.sendto(b"battery?", dest)  # not in SDK mode yet: silence, no state either
        with pytest.raises(TimeoutError):
            cmd.settimeout(0.3)
            cmd.recvfrom(64)
        with pytest.raises(TimeoutError):
            state.recvfrom(2048)
        cmd.settimeout(2.0)
        reply, src = ask(cmd, dest, "command")
        assert reply == b"ok" and src == dest
        t0 = time.monotonic()
        stamps = []
        for _ in range(11):
            data, src = state.recvfrom(2048)
            stamps.append(time.monotonic())
            assert src[0] == "127.0.0.2"  # clients key drones by the source IP
            assert data.startswith(b"pitch:") and data.endswith(b";\r\n")
        assert 0.7 < stamps[-1] - stamps[0] < 1.4  # 10 Hz
        assert time.monotonic() - t0 < 2.0
        truth = sim.ground_truth()
        assert truth.world_T_body.t[2] == pytest.approx(COURSE.room.floor_z_m)


def test_two_drones_on_one_port_number_different_addresses() -> None:
    cmd, state = udp(), udp()
    port = state.getsockname()[1]
    probe = udp(addr="127.0.0.2")
    free = probe.getsockname()[1]
    probe.close()
    cfgs = [SimConfig(address=a, cmd_port=free, state_port=port, video=False, drone=_drone(b))
            for a, b in (("127.0.0.2", 40.0), ("127.0.0.3", 70.0))]
    with SimServer(COURSE, CAMERA, cfgs[0]) as a, SimServer(COURSE, CAMERA, cfgs[1]) as b:
        assert a.cmd_port == b.cmd_port == free
        assert ask(cmd, ("127.0.0.2", free), "command")[0] == b"ok"
        assert ask(cmd, ("127.0.0.3", free), "command")[0] == b"ok"
        assert ask(cmd, ("127.0.0.2", free), "battery?")[0] == b"40\r\n"
        assert ask(cmd, ("127.0.0.3", free), "battery?")[0] == b"70\r\n"
        seen: dict[str, bytes] = {}
        while len(seen) < 2:
            data, src = state.recvfrom(2048)
            seen[src[0]] = data
        assert b"bat:40;" in seen["127.0.0.2"] and b"bat:70;" in seen["127.0.0.3"]


def _drone(battery: float):
    from tellonav.sim.drone import DroneConfig

    return DroneConfig(battery_start_pct=battery)


def test_time_scale_runs_the_simulated_clock_faster() -> None:
    cmd = udp(6.0)
    with SimServer(COURSE, CAMERA, SimConfig(address="127.0.0.2", cmd_port=0, video=False, time_scale=4.0,
                                             state_port=9)) as sim:
        dest = ("127.0.0.2", sim.cmd_port)
        ask(cmd, dest, "command")
        t0 = time.monotonic()
        assert ask(cmd, dest, "takeoff")[0] == b"ok"
        wall = time.monotonic() - t0
        assert 0.8 < wall < 1.6  # the 4 s take-off in a quarter of the time
        assert sim.sim_time_ns() / 1e9 > 4.0
        assert sim.body_state().height_above_floor_m == pytest.approx(0.8, abs=0.05)


class _Truths(LinkObserver):
    def __init__(self, fail_after: int | None = None) -> None:
        self.items: list[GroundTruth] = []
        self.fail_after = fail_after

    def on_ground_truth(self, truth: GroundTruth) -> None:
        if self.fail_after is not None and len(self.items) >= self.fail_after:
            raise RuntimeError("observer broke")
        self.items.append(truth)


def test_observer_gets_ground_truth_and_a_failing_thread_is_reported() -> None:
    good = _Truths()
    sim = SimServer(COURSE, CAMERA, SimConfig(address="127.0.0.2", cmd_port=0, video=False, ground_truth_hz=50.0),
                    observer=good)
    time.sleep(0.5)
    sim.close()
    stamps = [t.stamp_ns for t in good.items]
    assert 15 <= len(stamps) <= 35 and stamps == sorted(stamps)
    bad = _Truths(fail_after=3)
    sim = SimServer(COURSE, CAMERA, SimConfig(address="127.0.0.2", cmd_port=0, video=False), observer=bad)
    deadline = time.monotonic() + 3.0
    while sim.running and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not sim.running  # the control thread died and stopped the server
    with pytest.raises(WorkerFailed) as info:
        sim.check()
    assert isinstance(info.value.__cause__, RuntimeError)
    with pytest.raises(WorkerFailed):
        sim.close()


def test_only_loopback_and_port_in_use_are_config_errors() -> None:
    with pytest.raises(ConfigError):
        SimConfig(address="192.168.10.1")
    with SimServer(COURSE, CAMERA, SimConfig(address="127.0.0.2", cmd_port=0, video=False)) as sim, \
            pytest.raises(ConfigError):
        SimServer(COURSE, CAMERA, SimConfig(address="127.0.0.2", cmd_port=sim.cmd_port, video=False))


@pytest.mark.slow
def test_video_is_h264_in_1460_byte_packets_with_the_markers_in_it() -> None:
    cmd, video = udp(6.0), udp(3.0)
    cfg = SimConfig(address="127.0.0.2", cmd_port=0, state_port=9, video_port=video.getsockname()[1],
                    keyframe_interval=10, time_scale=4.0,  # frames the renderer cannot make in time are skipped
                    video_latency_s=4.0)  # 4 simulated seconds: 1 s of wall time
    with SimServer(COURSE, CAMERA, cfg) as sim:
        assert sim.wait_video_ready(30.0)
        dest = ("127.0.0.2", sim.cmd_port)
        ask(cmd, dest, "command")
        assert ask(cmd, dest, "takeoff")[0] == b"ok"  # from the floor the wall markers are above the view
        assert ask(cmd, dest, "streamon")[0] == b"ok"
        codec = av.CodecContext.create("h264", "r")
        sizes, frames = [], []
        t0 = time.monotonic()
        while len(frames) < 4 and time.monotonic() - t0 < 15.0:
            data, src = video.recvfrom(2048)
            if not sizes:
                assert time.monotonic() - t0 > 0.95  # the configured latency
            assert src[0] == "127.0.0.2"
            sizes.append(len(data))
            for packet in codec.parse(data):
                frames += codec.decode(packet)
        assert ask(cmd, dest, "streamoff")[0] == b"ok"
    assert len(frames) >= 4
    assert max(sizes) == 1460 and min(sizes) < 1460
    assert sizes[0] < 64 and sizes[1] < 64  # SPS and PPS travel alone before the keyframe
    image = frames[-1].to_ndarray(format="bgr24")
    assert image.shape == (720, 960, 3)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_7X7_100))
    ids = det.detectMarkers(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))[1]
    assert ids is not None and set(ids.ravel().tolist()) & {1, 2, 3} == {1, 2, 3}  # the wall ahead


def test_cli_sim_serves_and_registers_its_own_record_subcommand(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from tellonav.sim import record

    parser = build_parser(["sim"])  # what `tellonav sim ...` builds: tellonav.sim.cli alone
    args = parser.parse_args(["sim", "record", "--course", "c.yaml", "--path", "p.yaml", "--out", "o.mcap",
                              "--seed", "7", "--background-scale", "2", "--noise", "0"])
    assert args.func is sim_cli.run_record and args.sim_command == "record"
    assert (args.course, args.path, args.out, args.seed, args.background_scale) == ("c.yaml", "p.yaml", "o.mcap", 7, 2)
    assert args.supersample == 2 and args.fps == 30.0 and not args.quiet  # the defaults sim record always had
    assert sim_cli.drone_config_from_args(args).seed == 7
    assert sim_cli.render_options_from_args(args, background_scale=2).noise_sigma == 0.0
    with pytest.raises(SystemExit):  # --path and --out are required
        parser.parse_args(["sim", "record", "--course", "c.yaml"])
    assert "required: --path, --out" in capsys.readouterr().err
    ran: list[str] = []
    monkeypatch.setattr(record, "run_sim_record", lambda a: ran.append(a.out) or 5)
    assert args.func(args) == 5 and ran == ["o.mcap"]  # sim record runs tellonav.sim.record's code
    args = parser.parse_args(["sim", "--course", "x.yaml", "--time-scale", "2"])
    assert args.func is sim_cli.run_sim and args.time_scale == 2.0 and args.sim_command is None
    cfg = sim_cli.sim_config_from_args(parser.parse_args(
        ["sim", "--address", "127.0.0.3", "--loss", "state=0.2", "--stray-prob", "0.1", "--sdk", "2.0"]))
    assert cfg.address == "127.0.0.3" and cfg.faults.state_loss == 0.2 and cfg.faults.stray_state_prob == 0.1
    assert cfg.drone.sdk == "2.0" and cfg.faults.command_loss == 0.0
    assert main(["sim"]) == 1  # no course: a clear error, not a traceback
    assert "--course" in capsys.readouterr().err


@pytest.mark.process
def test_the_served_sim_lowers_its_own_cpu_priority_by_nice() -> None:
    """It renders what a real Tello renders on board, so the ground-station processes go first."""
    assert build_parser().parse_args(["sim", "--course", "c.yaml"]).nice == 10
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sim", "--course", "c.yaml", "--nice", "20"])
    ours = os.getpriority(os.PRIO_PROCESS, 0)
    for nice in (0, 7):
        sim = start_tellonav("sim", "--course", "config/courses/walls.yaml", "--address", "127.0.0.4",
                             "--cmd-port", "0", "--state-port", str(free_udp_port()),
                             "--video-port", str(free_udp_port()), "--nice", str(nice))
        try:
            line = sim.stdout.readline() if sim.stdout else ""
            assert "serving" in line, line
            assert os.getpriority(os.PRIO_PROCESS, sim.pid) == min(ours + nice, 19)
        finally:
            stop_process(sim, timeout_s=5)
