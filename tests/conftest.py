"""Shared test fixtures and helpers: where the repo and the real third-party data are, free loopback ports,
and ``tellonav`` run as a process."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tellonav.testdata import testdata_dir

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def testdata() -> Path:
    """The real photos and Tello video of ../shared/data (TELLONAV_TESTDATA); skip when absent."""
    d = testdata_dir()
    if not d.is_dir():
        pytest.skip(f"real test data not found at {d} (set TELLONAV_TESTDATA)")
    return d


def need_testdata(relative: str) -> Path:
    """The file or folder ``relative`` of the real test data; the test is skipped where it is absent."""
    p = testdata_dir() / relative
    if not p.exists():
        pytest.skip(f"real test data not found: {p} (set TELLONAV_TESTDATA)")
    return p


@pytest.fixture
def repo() -> Path:
    return REPO


# Ports handed out in this test session: the kernel may give the same free port to two binds in a row
# (a drone's state and video ports, say), and the second real bind then fails.
_HANDED_OUT: set[tuple[int, str, int]] = set()


def _free_port(kind: int, ip: str) -> int:
    while True:
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind((ip, 0))
            port = int(s.getsockname()[1])
        if (kind, ip, port) not in _HANDED_OUT:
            _HANDED_OUT.add((kind, ip, port))
            return port


def free_tcp_port(ip: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (for a zenoh endpoint), not handed out before."""
    return _free_port(socket.SOCK_STREAM, ip)


def free_udp_port(ip: str = "127.0.0.1") -> int:
    """A UDP port that was free on ``ip`` a moment ago, not handed out before."""
    return _free_port(socket.SOCK_DGRAM, ip)


def tellonav_argv(*args: str | Path) -> list[str]:
    """The command line of ``tellonav ARGS...`` as this interpreter runs it."""
    return [sys.executable, "-m", "tellonav.cli", *map(str, args)]


def run_tellonav(*args: str | Path, timeout_s: float = 120) -> subprocess.CompletedProcess[str]:
    """``tellonav ARGS...`` run to its end in the repository, its output captured as text."""
    return subprocess.run(
        tellonav_argv(*args), cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False
    )


def start_tellonav(*args: str | Path, **popen: Any) -> subprocess.Popen[str]:
    """``tellonav ARGS...`` started in the repository, stdout and stderr piped as text (``popen``: more)."""
    return subprocess.Popen(
        tellonav_argv(*args), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen
    )


def stop_process(proc: subprocess.Popen, timeout_s: float = 10) -> None:
    """SIGTERM, and SIGKILL if it has not ended within ``timeout_s``."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def map_text(*x_m: float) -> str:
    """A tellonav map file (``format: tellonav-map/1``, DICT_7X7_100, origin 1): markers 1, 2, ... of 0.0957 m
    at (x, 0, 0) for each x of ``x_m``, unrotated, with a zero covariance; each field on a line of its own."""
    covariance = "[" + ", ".join(["0.0"] * 36) + "]"
    markers = "".join(
        f"  - id: {i}\n    size_m: 0.0957\n    position_m: [{x!r}, 0.0, 0.0]\n"
        f"    orientation_xyzw: [0.0, 0.0, 0.0, 1.0]\n    covariance: {covariance}\n"
        for i, x in enumerate(map(float, x_m), 1)
    )
    return f"format: tellonav-map/1\nframe: world\ndictionary: DICT_7X7_100\norigin_id: 1\nmarkers:\n{markers}"
