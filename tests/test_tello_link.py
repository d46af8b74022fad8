"""``Tello`` end to end against loopback fake drones: several drones at once, SI methods, reads,
connect failures, rc and emergency, and the ``tellonav status`` command as a process."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time

import pytest
from conftest import REPO, free_udp_port
from fakes import REAL_STATE_13, REAL_STATE_20, FakeDrone, Reply, default_script

from tellonav.errors import ConfigError, TelloTimeout
from tellonav.messages import CommandRecord, LinkObserver, TelloState
from tellonav.tello.link import Tello, TelloConfig


def config_for(drone: FakeDrone, **kw) -> TelloConfig:
    base = dict(
        drone_ip=drone.ip,
        drone_cmd_port=drone.port,
        local_ip="127.0.0.1",
        local_cmd_port=0,
        state_port=free_udp_port(),
        video_port=free_udp_port(),
        query_timeout_s=0.3,
        command_timeout_s=0.5,
        connect_state_timeout_s=1.5,
    )
    return TelloConfig(**{**base, **kw})


class Recorder(LinkObserver):
    def __init__(self) -> None:
        self.commands: list[CommandRecord] = []
        self.states: list[TelloState | None] = []
        self.lock = threading.Lock()

    def on_command(self, record: CommandRecord) -> None:
        with self.lock:
            self.commands.append(record)

    def on_state(self, stamp_ns: int, raw: bytes, state: TelloState | None) -> None:
        with self.lock:
            self.states.append(state)


def test_default_config_is_the_real_tello_but_only_as_a_default() -> None:
    c = TelloConfig()
    assert (c.drone_ip, c.drone_cmd_port, c.local_cmd_port, c.state_port, c.video_port) == (
        "192.168.10.1", 8889, 0, 8890, 11111,
    )  # fmt: skip
    assert c.command_timeout_s == 7.0 and c.query_timeout_s < c.command_timeout_s
    with pytest.raises(ConfigError):
        TelloConfig(state_port=70000)
    with pytest.raises(ConfigError):
        TelloConfig(rc_rate_hz=0)


def test_two_drones_on_one_machine_do_not_cross_talk() -> None:
    live_13 = REAL_STATE_13.replace(b"bat:51", b"bat:76")
    with (
        FakeDrone("127.0.0.2", script=default_script({"battery?": "87"})) as a,
        FakeDrone("127.0.0.3", script=default_script({"battery?": "42", "sdk?": "30"})) as b,
    ):
        ca, cb = config_for(a), config_for(b)
        a.stream_state(("127.0.0.1", ca.state_port), REAL_STATE_20)
        b.stream_state(("127.0.0.1", cb.state_port), live_13)
        # each drone also sprays the *other* client's state port: the IP filter must drop it
        a.stream_state(("127.0.0.1", cb.state_port), REAL_STATE_20)
        obs_a, obs_b = Recorder(), Recorder()
        with Tello(ca, obs_a) as ta, Tello(cb, obs_b) as tb:
            sa, sb = ta.connect(), tb.connect()
            assert (sa.sdk, sa.battery_frac) == ("2.0", pytest.approx(0.51))
            assert (sb.sdk, sb.battery_frac) == ("1.3", pytest.approx(0.76))
            results: dict[str, float] = {}
            threads = [
                threading.Thread(target=lambda: results.__setitem__("a", ta.query_battery())),
                threading.Thread(target=lambda: results.__setitem__("b", tb.query_battery())),
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            assert results == {"a": pytest.approx(0.87), "b": pytest.approx(0.42)}
            assert (ta.query_sdk(), tb.query_sdk()) == ("2.0", "3.0")
            time.sleep(0.1)
            assert tb.state is not None and tb.state.sdk == "1.3"  # never A's packets
            assert tb.state_receiver.stats().foreign > 0
            ta.check()
            tb.check()
        assert a.commands() == ["command", "battery?", "sdk?"] == b.commands()
        assert [r.command for r in obs_a.commands] == ["command", "battery?", "sdk?"]
        assert all(s is None or s.sdk == "1.3" for s in obs_b.states)


def test_reads_convert_to_si() -> None:
    with FakeDrone("127.0.0.2") as drone:
        cfg = config_for(drone)
        drone.stream_state(("127.0.0.1", cfg.state_port))
        with Tello(cfg) as t:
            t.connect()
            assert t.query_battery() == pytest.approx(0.87)
            assert t.query_height_m() == pytest.approx(1.5)
            assert t.query_tof_m() == pytest.approx(0.801)
            assert t.query_speed_mps() == pytest.approx(1.0)
            assert t.query_flight_time_s() == 11.0
            assert t.query_temperature_c() == (58.0, 62.0)
            assert t.query_baro_m() == pytest.approx(147.94)
            assert t.query_wifi_snr() == 90
            assert t.query_serial() == "0TQZH77ED00XYZ"
            assert t.query_attitude_rad() == pytest.approx((math.radians(-1), math.radians(-3), math.radians(-45)))


def test_sdk13_drone_reports_sdk_13() -> None:
    with FakeDrone("127.0.0.2", script=default_script({"sdk?": "unknown command: sdk?"})) as drone:
        cfg = config_for(drone)
        drone.stream_state(("127.0.0.1", cfg.state_port), REAL_STATE_13)
        with Tello(cfg) as t:
            assert t.connect().sdk == "1.3"
            assert t.query_sdk() == "1.3"


def test_movements_in_si_become_exact_sdk_commands() -> None:
    with FakeDrone("127.0.0.2") as drone:
        cfg = config_for(drone)
        with Tello(cfg) as t:
            t.send("takeoff")  # takeoff()/land() wait for the state to confirm: tests/test_tello_flight.py
            t.move_forward(0.5)
            t.move_back(0.2)
            t.move_left(1.0)
            t.move_right(0.3)
            t.move_up(0.25)
            t.move_down(5.0)
            t.rotate(math.radians(90))
            t.rotate(-math.radians(45))
            t.rotate_cw(math.pi)
            t.go(1.0, 0.0, 0.5, 0.5)
            t.set_speed(0.3)
            t.flip("f")
            t.streamon()
            t.stop()
            t.send("land")
            with pytest.raises(ValueError):
                t.move_up(0.1)  # below the SDK's 20 cm: refused before anything is sent
            with pytest.raises(ValueError):
                t.rotate(math.radians(400))
        assert drone.commands() == [
            "takeoff", "forward 50", "back 20", "left 100", "right 30", "up 25", "down 500", "ccw 90", "cw 45",
            "cw 180", "go 100 0 50 50", "speed 30", "flip f", "streamon", "stop", "land",
        ]  # fmt: skip


def test_connect_without_state_packets_times_out() -> None:
    with FakeDrone("127.0.0.2") as drone:
        cfg = config_for(drone, connect_state_timeout_s=0.3)
        with Tello(cfg) as t, pytest.raises(TelloTimeout, match="state"):
            t.connect()


def test_connect_to_a_silent_address_times_out_after_retries() -> None:
    cfg = TelloConfig(
        drone_ip="127.0.0.2", drone_cmd_port=free_udp_port("127.0.0.2"), local_ip="127.0.0.1", local_cmd_port=0,
        state_port=free_udp_port(), video_port=free_udp_port(), query_timeout_s=0.1, retries=2,
    )  # fmt: skip
    obs = Recorder()
    with Tello(cfg, obs) as t, pytest.raises(TelloTimeout, match="command"):
        t.connect()
    assert [r.attempt for r in obs.commands] == [1, 2, 3]


def test_rc_stream_and_emergency() -> None:
    with FakeDrone("127.0.0.2") as drone:
        cfg = config_for(drone, rc_rate_hz=50.0)
        with Tello(cfg) as t:
            with pytest.raises(ValueError):
                t.set_rc(math.nan, 0, 0, 0)
            t.set_rc(0.3, -0.2, 0.0, -0.1)
            time.sleep(0.15)
            t.emergency()
            n_rc = len(drone.commands("rc "))
            time.sleep(0.15)
            assert len(drone.commands("rc ")) == n_rc  # emergency also ends the rc stream
            t.check()
        rcs = drone.commands("rc ")
        assert len(rcs) >= 4 and set(rcs) == {"rc 30 -20 0 -10"}
        after = drone.commands()[drone.commands().index("emergency") + 1 :]
        assert len(after) <= 1  # at most the one rc tick already under way when emergency went out


def test_a_port_in_use_is_a_config_error_and_nothing_leaks() -> None:
    with FakeDrone("127.0.0.2") as drone, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", 0))
        cfg = config_for(drone, local_cmd_port=free_udp_port(), video_port=squatter.getsockname()[1])
        with pytest.raises(ConfigError, match="video"):
            Tello(cfg)
        # the command and state sockets opened before the failure were closed again
        with Tello(config_for(drone, local_cmd_port=cfg.local_cmd_port, state_port=cfg.state_port)) as t:
            assert t.send("takeoff") == "ok"


def _run_cli(*args: str, timeout: float = 20.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "tellonav.cli", *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_status_command_as_a_process() -> None:
    with FakeDrone("127.0.0.4") as drone:
        state_port = free_udp_port()
        drone.stream_state(("127.0.0.1", state_port))
        proc = _run_cli(
            "status", "--drone", "127.0.0.4", "--cmd-port", str(drone.port), "--local-ip", "127.0.0.1",
            "--local-cmd-port", "0", "--state-port", str(state_port), "--video-port", str(free_udp_port()),
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "battery      87 %" in proc.stdout
    assert "sdk          2.0 (state packets: SDK 2.0)" in proc.stdout
    assert "baro 147.94 m" in proc.stdout


def test_status_command_without_a_drone_fails_cleanly() -> None:
    port = free_udp_port("127.0.0.4")
    proc = _run_cli(
        "status", "--drone", "127.0.0.4", "--cmd-port", str(port), "--local-ip", "127.0.0.1", "--local-cmd-port",
        "0", "--state-port", str(free_udp_port()), "--video-port", str(free_udp_port()), "--timeout", "0.2",
    )  # fmt: skip
    assert proc.returncode == 1
    assert "tellonav: error: no reply to 'command'" in proc.stderr


def test_connect_retries_a_lost_command_reply() -> None:
    # The first "command" reply is lost: connect succeeds on the retry (command is repeat-safe).
    def script(command: str, n: int) -> list[Reply]:
        if command == "command":
            return [] if n == 1 else [Reply("ok", delay_s=0.05)]
        return default_script()(command, n)

    with FakeDrone("127.0.0.2", script=script) as drone:
        cfg = config_for(drone, query_timeout_s=0.2)
        drone.stream_state(("127.0.0.1", cfg.state_port))
        with Tello(cfg) as t:
            assert t.connect().sdk == "2.0"
            assert t.channel.stats().retries == 1
