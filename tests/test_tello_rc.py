"""The rc stream: fixed rate, clamping, staleness (deterministic with an injected clock), failures."""

from __future__ import annotations

import itertools
import time

import pytest
from fakes import FakeDrone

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


def virtual_time(clock: FakeClock, until_s: float):  # type: ignore[no-untyped-def]
    """A ``wait`` for RcSender that advances the fake clock instead of sleeping; True (stop) at ``until_s``."""
    end_ns = clock.now_ns + round(until_s * 1e9)

    def wait(seconds: float) -> bool:
        clock.advance(seconds)
        return clock.now_ns >= end_ns

    return wait


def test_rate_is_fixed_at_20_hz_and_a_stall_does_not_burst() -> None:
    clock = FakeClock()
    stamps: list[int] = []
    rc = RcSender(lambda c: stamps.append(clock()), rate_hz=20.0, clock=clock, wait=virtual_time(clock, 1.0))
    rc.set(0.1, 0.0, 0.0, 0.0)
    rc.start()
    rc._thread.join(2.0)  # type: ignore[union-attr]  # the virtual second passes at once
    assert len(stamps) == 20
    assert {b - a for a, b in itertools.pairwise(stamps)} == {50_000_000}

    # a send that takes 0.3 s (the process was suspended): the schedule restarts, no burst to catch up
    clock, stamps = FakeClock(), []

    def slow(command: str) -> None:
        stamps.append(clock())
        if len(stamps) == 3:
            clock.advance(0.3)

    rc = RcSender(slow, rate_hz=20.0, clock=clock, wait=virtual_time(clock, 1.0))
    rc.start()
    rc._thread.join(2.0)  # type: ignore[union-attr]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert min(gaps) == 50_000_000 and max(gaps) == 300_000_000  # the 4th right after the stall, then 20 Hz


def test_stream_goes_neutral_when_the_controller_stalls() -> None:
    clock = FakeClock()
    sent: list[tuple[int, str]] = []
    t_set = clock()
    rc = RcSender(lambda c: sent.append((clock() - t_set, c)), rate_hz=20.0, max_age_s=0.3, clock=clock,
                  wait=virtual_time(clock, 0.7))
    rc.set(0.5, 0.0, -0.25, 0.0)
    rc.start()  # and no new setpoint: stale after 0.3 s
    rc._thread.join(2.0)  # type: ignore[union-attr]
    assert {c for t, c in sent if t <= 300_000_000} == {"rc 50 0 -25 0"}
    assert {c for t, c in sent if t > 300_000_000} == {"rc 0 0 0 0"}
    assert len(sent) == 14


def test_the_stream_reaches_a_drone_over_udp() -> None:
    with FakeDrone() as drone:
        ch = CommandChannel(drone.ip, drone.port, ("127.0.0.1", 0))
        rc = RcSender(ch.send_no_reply, rate_hz=50.0)
        try:
            rc.set(0.5, 0.0, -0.25, 0.0)
            rc.start()
            deadline = time.monotonic() + 2.0
            while len(drone.commands("rc ")) < 5 and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            rc.close()
            ch.close()
        assert drone.commands("rc ")[:5] == ["rc 50 0 -25 0"] * 5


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
