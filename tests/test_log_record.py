"""``tellonav record`` against the simulator served on loopback, both as real processes: Ctrl-C (SIGINT)
ends the recording with a cleanly closed log holding the link's state, commands and video."""

from __future__ import annotations

import re
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import REPO, free_udp_port, run_tellonav, start_tellonav, stop_process

from tellonav.log import open_log
from tellonav.messages import CommandOutcome


@pytest.fixture
def simulator() -> Iterator[tuple[int, int, int]]:
    state_port, video_port = free_udp_port(), free_udp_port()
    proc = start_tellonav(
        "sim", "--course", REPO / "config/courses/rect13.yaml", "--camera", REPO / "config/cameras/tello.yaml",
        "--address", "127.0.0.1", "--cmd-port", "0",
        "--state-port", str(state_port), "--video-port", str(video_port), "--sdk", "2.0",
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.search(r"on 127\.0\.0\.1:(\d+)", line)
        assert m, f"simulator did not start: {line!r} {proc.stderr.read() if proc.poll() is not None else ''}"
        yield int(m.group(1)), state_port, video_port
    finally:
        stop_process(proc)


def test_record_until_ctrl_c(simulator: tuple[int, int, int], tmp_path: Path) -> None:
    cmd_port, state_port, video_port = simulator
    out = tmp_path / "live.mcap"
    rec = start_tellonav(
        "record", "--drone", "127.0.0.1", "--cmd-port", str(cmd_port), "--local-ip", "127.0.0.1",
        "--local-cmd-port", "0", "--state-port", str(state_port), "--video-port", str(video_port), "--out", out,
    )  # fmt: skip
    assert rec.stdout is not None
    started = rec.stdout.readline()
    assert "recording 127.0.0.1" in started, rec.stderr.read() if rec.poll() is not None else started
    time.sleep(2.5)
    rec.send_signal(signal.SIGINT)
    stdout, stderr = rec.communicate(timeout=30)
    assert rec.returncode == 0, stderr
    assert f"closed {out}" in stdout
    with open_log(out) as r:
        s = r.summary()
        commands = [m.payload for m in r.messages(topics="/tello/commands")]
        states = [m.payload for m in r.messages(topics="/tello/state")]
        video = [m.payload for m in r.messages(topics="/tello/video")]
        meta = r.metadata()["tellonav.run"]
    assert s.closed_cleanly
    assert [c.command for c in commands[:2]] == ["command", "streamon"]
    assert all(c.outcome is CommandOutcome.OK and c.reply_ns >= c.sent_ns for c in commands[:2])
    assert len(states) >= 15  # 10 Hz for ~2.5 s
    assert s.count("/tello/state_raw") == len(states)
    assert video and video[0].keyframe  # the stream starts with a decodable keyframe
    assert meta["drone"] == f"127.0.0.1:{cmd_port}"


def test_record_reports_a_silent_drone(tmp_path: Path) -> None:
    """Nobody answers on the command port: a clear error and exit 1, and the log is still valid."""
    out = tmp_path / "none.mcap"
    res = run_tellonav(
        "record", "--drone", "127.0.0.1", "--cmd-port", str(free_udp_port()), "--local-ip", "127.0.0.1",
        "--local-cmd-port", "0", "--state-port", str(free_udp_port()), "--video-port", str(free_udp_port()),
        "--out", out,
    )  # fmt: skip
    assert res.returncode == 1
    assert res.stderr.startswith("tellonav: error: ")
    assert "command" in res.stderr
    with open_log(out) as r:
        assert r.closed_cleanly
