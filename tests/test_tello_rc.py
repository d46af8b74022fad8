"""The rc stream: fixed rate, clamping, staleness (deterministic with an injected clock), failures."""

from __future__ import annotations

import itertools
import statistics
import threading
import time

import pytest
from test_tello_fakes import FakeDrone

from tellonav.errors import WorkerFailed
from tellonav.tello.commands import CommandChannel
from tellonav.tello.rc import RcSender


class FakeClock:
    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.now_ns

    def advance(self, seconds: float) -> None:
        self.now_ns += round(seconds * 1e9)


def test_setpoints_are_clamped_and_go_stale_deterministically() -> None:
    clock = FakeClock()
    sent: list[str] = []
    rc = RcSender(sent.append, rate_hz=20.0, max_age_s=0.5, clock=clock)
    assert rc.tick() == "rc 0 0 0 0"  # nothing set yet: hover
    rc.set(1.5, -2.0, 0.333, -0.5)
    assert rc.tick() == "rc 100 -100 33 -50"
    clock.advance(0.5)
    assert rc.tick() == "rc 100 -100 33 -50"  # exactly max_age old: still valid
    clock.advance(0.001)
    assert rc.tick() == "rc 0 0 0 0"  # older than max_age: a stalled controller leaves it hovering
    clock.advance(10.0)
    assert rc.current_command() == "rc 0 0 0 0"
    rc.set(0.0, 0.25, 0.0, 0.1)
    assert rc.tick() == "rc 0 25 0 10"
    assert sent == [
        "rc 0 0 0 0",
        "rc 100 -100 33 -50",
        "rc 100 -100 33 -50",
        "rc 0 0 0 0",
        "rc 0 25 0 10",
    ]
    st = rc.stats()
    assert st.sent == 5 and st.neutral_stale == 2


def test_nan_setpoint_is_refused_in_the_callers_thread() -> None:
    rc = RcSender(lambda _: None)
    rc.set(0.2, 0, 0, 0)
    with pytest.raises(ValueError):
        rc.set(float("nan"), 0, 0, 0)
    assert rc.current_command() == "rc 20 0 0 0"  # the previous setpoint stands


def test_rate_is_fixed_at_20_hz() -> None:
    stamps: list[float] = []
    lock = threading.Lock()

    def sink(command: str) -> None:
        with lock:
            stamps.append(time.monotonic())

    rc = RcSender(sink, rate_hz=20.0)
    rc.set(0.1, 0.0, 0.0, 0.0)
    rc.start()
    time.sleep(1.0)
    rc.close()
    with lock:
        n = len(stamps)
        gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert 16 <= n <= 22
    assert statistics.median(gaps) == pytest.approx(0.05, abs=0.01)


def test_stream_over_udp_goes_neutral_when_the_controller_stalls() -> None:
    with FakeDrone() as drone:
        ch = CommandChannel(drone.ip, drone.port, ("127.0.0.1", 0))
        rc = RcSender(ch.send_no_reply, rate_hz=20.0, max_age_s=0.3)
        try:
            rc.set(0.5, 0.0, -0.25, 0.0)
            t_set = time.monotonic()
            rc.start()
            time.sleep(0.7)  # no new setpoint: stale after 0.3 s
        finally:
            rc.close()
            ch.close()
        sent = ch.stats().no_reply_sent
        # the last datagram may still be on its way through the drone's receive thread
        deadline = time.monotonic() + 2.0
        while sum(c.startswith("rc ") for _, c in list(drone.received)) < sent and time.monotonic() < deadline:
            time.sleep(0.01)
        rcs = [(t - t_set, c) for t, c in list(drone.received) if c.startswith("rc ")]
    early = [c for t, c in rcs if t < 0.25]
    late = [c for t, c in rcs if t > 0.4]
    assert early and set(early) == {"rc 50 0 -25 0"}
    assert late and set(late) == {"rc 0 0 0 0"}
    assert sent == len(rcs)


def test_a_failing_send_is_reported_by_check() -> None:
    def sink(command: str) -> None:
        raise OSError("network is unreachable")

    rc = RcSender(sink, rate_hz=50.0)
    rc.start()
    deadline = time.monotonic() + 2.0
    while rc.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not rc.running
    with pytest.raises(WorkerFailed, match="unreachable"):
        rc.check()
    rc.close()
