"""Link faults: seeded, at the rates asked, per channel, and really applied by the UDP server."""

from __future__ import annotations

import socket
import time

import pytest
from conftest import REPO

from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.errors import ConfigError
from tellonav.sim.faults import FaultConfig, FaultInjector, parse_loss
from tellonav.sim.server import SimConfig, SimServer

N = 5000


def rate(draw, n: int = N) -> float:
    return sum(1 for _ in range(n) if draw()) / n


def test_loss_rates_per_channel_match_the_config() -> None:
    f = FaultInjector(FaultConfig(seed=11, command_loss=0.2, reply_loss=0.1, state_loss=0.3, video_packet_loss=0.05))
    # Binomial standard deviation at n=5000 is <= 0.007: 0.025 is > 3.5 sigma.
    assert rate(f.drop_command) == pytest.approx(0.2, abs=0.025)
    assert rate(lambda: f.reply_delays_ns() == []) == pytest.approx(0.1, abs=0.025)
    assert rate(f.drop_state) == pytest.approx(0.3, abs=0.025)
    assert rate(f.drop_video_packet) == pytest.approx(0.05, abs=0.015)


def test_late_doubled_and_stray() -> None:
    f = FaultInjector(FaultConfig(seed=2, reply_late_prob=0.25, reply_late_ms=300.0, reply_double_prob=0.1,
                                  stray_state_prob=0.4))
    plans = [f.reply_delays_ns() for _ in range(N)]
    assert sum(p[0] == 300_000_000 for p in plans) / N == pytest.approx(0.25, abs=0.025)
    assert sum(len(p) == 2 for p in plans) / N == pytest.approx(0.1, abs=0.02)
    assert all(p[1] > p[0] for p in plans if len(p) == 2)
    strays = [f.stray_packet() for _ in range(N)]
    got = [s for s in strays if s is not None]
    assert len(got) / N == pytest.approx(0.4, abs=0.025)
    assert all(s[0] == 0xCC and len(s) >= 15 for s in got)
    assert all(not s.decode("latin-1").isprintable() for s in got[:50])  # binary, not a state line


def test_seeded_and_channels_independent() -> None:
    a = FaultInjector(FaultConfig(seed=5, command_loss=0.5))
    b = FaultInjector(FaultConfig(seed=5, command_loss=0.5, state_loss=0.9, stray_state_prob=0.5))
    c = FaultInjector(FaultConfig(seed=6, command_loss=0.5))
    seq_a = [a.drop_command() for _ in range(200)]
    seq_b = []
    for _ in range(200):
        b.drop_state()  # other channels drawing in between change nothing here
        b.stray_packet()
        seq_b.append(b.drop_command())
    assert seq_a == seq_b
    assert seq_a != [c.drop_command() for _ in range(200)]
    none = FaultInjector(FaultConfig(seed=5))
    assert not any(none.drop_command() or none.drop_state() or none.stray_packet() for _ in range(1000))


def test_config_checks_and_loss_spec() -> None:
    with pytest.raises(ConfigError):
        FaultConfig(state_loss=1.5)
    with pytest.raises(ConfigError):
        parse_loss("bogus=0.1")
    assert parse_loss("0.1") == {"command_loss": 0.1, "reply_loss": 0.1, "state_loss": 0.1, "video_packet_loss": 0.1}
    assert parse_loss("state=0.2,video=0.01") == {"state_loss": 0.2, "video_packet_loss": 0.01}


def _server(faults: FaultConfig, state_port: int, time_scale: float) -> SimServer:
    course = load_course(REPO / "config/courses/walls.yaml")
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    cfg = SimConfig(address="127.0.0.2", cmd_port=0, state_port=state_port, video=False, faults=faults,
                    time_scale=time_scale)
    return SimServer(course, camera, cfg)


def _sock(timeout: float = 0.5) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.settimeout(timeout)
    return s


def _drain(s: socket.socket, quiet_s: float, max_s: float = 5.0) -> list[bytes]:
    """Datagrams until none came for ``quiet_s`` or ``max_s`` passed."""
    out = []
    end = time.monotonic() + max_s
    s.settimeout(quiet_s)
    while time.monotonic() < end:
        try:
            out.append(s.recvfrom(2048)[0])
        except TimeoutError:
            break
    return out


def test_server_drops_commands_and_sends_stray_state_packets_at_the_rates_asked() -> None:
    state = _sock()
    cmd = _sock()
    faults = FaultConfig(seed=9, command_loss=0.25, state_loss=0.2, stray_state_prob=0.3)
    with _server(faults, state.getsockname()[1], time_scale=10.0) as sim:
        dest = ("127.0.0.2", sim.cmd_port)
        for _ in range(20):  # "command" itself may be lost: retry until SDK mode
            cmd.sendto(b"command", dest)
            try:
                if cmd.recvfrom(64)[0] == b"ok":
                    break
            except TimeoutError:
                continue
        n_cmd = 400
        for _ in range(n_cmd):
            cmd.sendto(b"battery?", dest)
            time.sleep(0.001)
        replies = _drain(cmd, 0.4)
        state.setblocking(False)
        while True:  # empty the buffer: count from here
            try:
                state.recvfrom(2048)
            except BlockingIOError:
                break
        ticks0 = sim.sent_counts["state_ticks"]
        packets = _drain(state, 0.5, max_s=2.0)  # 20 simulated seconds of 10 Hz state
        ticks = sim.sent_counts["state_ticks"] - ticks0
    text = [p for p in packets if p[:1] != b"\xcc"]
    stray = [p for p in packets if p[:1] == b"\xcc"]
    assert all(p.startswith(b"pitch:") for p in text)
    assert len(replies) / n_cmd == pytest.approx(0.75, abs=0.08)
    assert ticks >= 150
    assert len(text) / ticks == pytest.approx(0.8, abs=0.09)
    assert len(stray) / ticks == pytest.approx(0.3, abs=0.09)


def test_server_late_and_doubled_replies() -> None:
    cmd = _sock(2.0)
    with _server(FaultConfig(seed=1, reply_late_prob=1.0, reply_late_ms=300.0, reply_double_prob=1.0,
                             reply_double_gap_ms=50.0), 9, time_scale=1.0) as sim:
        t0 = time.monotonic()
        cmd.sendto(b"command", ("127.0.0.2", sim.cmd_port))
        first = cmd.recvfrom(64)[0]
        t1 = time.monotonic()
        second = cmd.recvfrom(64)[0]
        t2 = time.monotonic()
    assert first == second == b"ok"
    assert 0.28 <= t1 - t0 <= 0.6
    assert 0.03 <= t2 - t1 <= 0.25
