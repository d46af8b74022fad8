"""The command channel against a scripted loopback drone: replies belong to their command, movements are
never repeated, safe commands are retried, rejections carry the drone's words, rc is never blocked."""

from __future__ import annotations

import itertools
import random
import socket
import threading
import time

import pytest
from fakes import FakeDrone, Recorder, Reply, default_script

from tellonav.errors import CommandRejected, TelloTimeout
from tellonav.messages import CommandOutcome
from tellonav.tello.commands import ChannelClosed, CommandChannel
from tellonav.tello.rc import RcSender


def channel(drone: FakeDrone, **kw) -> CommandChannel:
    kw.setdefault("query_timeout_s", 0.3)
    kw.setdefault("command_timeout_s", 0.3)
    return CommandChannel(drone.ip, drone.port, ("127.0.0.1", 0), **kw)


def test_replies_and_records() -> None:
    obs = Recorder()
    with FakeDrone() as drone:
        ch = channel(drone, observer=obs)
        try:
            assert ch.send("command") == "ok"
            assert ch.send("battery?") == "87"
            assert ch.send("height?") == "15dm"
        finally:
            ch.close()
    assert [(r.command, r.reply, r.outcome, r.attempt) for r in obs.commands] == [
        ("command", "ok", CommandOutcome.OK, 1),
        ("battery?", "87", CommandOutcome.OK, 1),
        ("height?", "15dm", CommandOutcome.OK, 1),
    ]
    assert all(r.reply_ns is not None and r.reply_ns >= r.sent_ns for r in obs.commands)


def test_late_reply_after_timeout_is_discarded_and_next_command_gets_its_own() -> None:
    def script(command: str, n: int) -> list[Reply]:
        if command == "battery?":
            return [Reply("87", delay_s=0.4)]  # arrives after the 0.2 s timeout
        return default_script()(command, n)

    with FakeDrone(script=script) as drone:
        ch = channel(drone, query_timeout_s=0.2, retries=0)
        try:
            with pytest.raises(TelloTimeout) as info:
                ch.send("battery?")
            assert info.value.command == "battery?"
            time.sleep(0.4)  # the late "87" is now queued in the socket
            assert ch.send("height?") == "15dm"  # never the stale "87"
            st = ch.stats()
            assert st.late_discarded == 1 and st.timeouts == 1 and st.replies == 1
        finally:
            ch.close()


def test_a_timed_out_commands_late_reply_is_collected_before_the_next_command() -> None:
    def script(command: str, n: int) -> list[Reply]:
        if command == "takeoff":
            return [Reply("ok", delay_s=0.6)]  # 0.4 s after takeoff gave up: battery? is in flight
        if command == "battery?":
            return [Reply("87", delay_s=0.9)]
        return default_script()(command, n)

    with FakeDrone(script=script) as drone:
        ch = channel(drone, command_timeout_s=0.2, query_timeout_s=2.0)
        try:
            with pytest.raises(TelloTimeout):
                ch.send("takeoff")
            # takeoff's "ok" is still outstanding: battery? goes out only after it came (or its window ended)
            assert ch.send("battery?") == "87"
            st = ch.stats()
            assert st.late_discarded == 1 and st.stale_discarded == 0
        finally:
            ch.close()
        assert drone.count("takeoff") == 1


def test_doubled_replies_do_not_shift_answers() -> None:
    def script(command: str, n: int) -> list[Reply]:
        return [r for r in default_script()(command, n) for _ in range(2)]  # every reply twice

    with FakeDrone(script=script) as drone:
        ch = channel(drone)
        try:
            answers = [ch.send(c) for c in ("command", "battery?", "height?", "streamon", "tof?", "time?")]
        finally:
            ch.close()
    assert answers == ["ok", "87", "15dm", "ok", "801mm", "11s"]


def test_movement_is_sent_exactly_once_when_its_ok_is_lost() -> None:
    def script(command: str, n: int) -> list[Reply]:
        return [] if command == "forward 50" else default_script()(command, n)

    obs = Recorder()
    with FakeDrone(script=script) as drone:
        ch = channel(drone, observer=obs, command_timeout_s=0.15, retries=5)
        try:
            with pytest.raises(TelloTimeout):
                ch.send("forward 50")
            time.sleep(0.1)
        finally:
            ch.close()
        assert drone.count("forward 50") == 1
    assert [(r.command, r.outcome, r.attempt) for r in obs.commands] == [("forward 50", CommandOutcome.TIMEOUT, 1)]


def test_safe_commands_are_retried_until_answered() -> None:
    def script(command: str, n: int) -> list[Reply]:
        if command == "command" and n <= 2:
            return []  # the first two replies are lost
        return default_script()(command, n)

    obs = Recorder()
    with FakeDrone(script=script) as drone:
        ch = channel(drone, observer=obs, query_timeout_s=0.1, retries=2)
        try:
            assert ch.send("command") == "ok"
        finally:
            ch.close()
        assert drone.count("command") == 3
    assert [(r.outcome, r.attempt) for r in obs.commands] == [
        (CommandOutcome.TIMEOUT, 1),
        (CommandOutcome.TIMEOUT, 2),
        (CommandOutcome.OK, 3),
    ]


def test_random_loss_never_repeats_movements_but_retries_reads() -> None:
    rng = random.Random(7)
    lock = threading.Lock()

    def script(command: str, n: int) -> list[Reply]:
        with lock:
            lost = rng.random() < 0.4
        return [] if lost else default_script()(command, n)

    movements = ["up 20", "cw 90", "forward 30", "land", "flip l", "go 50 0 0 20"] * 3
    timeouts = 0
    with FakeDrone(script=script) as drone:
        ch = channel(drone, query_timeout_s=0.05, command_timeout_s=0.05, retries=6)
        try:
            for m in movements:
                try:
                    assert ch.send(m) == "ok"
                except TelloTimeout:
                    timeouts += 1
            for _ in range(10):
                assert ch.send("battery?") == "87"  # 0.4**7: a read is practically never lost
        finally:
            ch.close()
        for m in set(movements):
            assert drone.count(m) == movements.count(m)  # one datagram per call, lost ok or not
        assert drone.count("battery?") > 10  # some reads needed a retry
    assert timeouts > 0  # the seeded loss did hit movements


def test_rejections_carry_the_drones_words_and_are_not_retried() -> None:
    def script(command: str, n: int) -> list[Reply]:
        if command == "flip f":
            return [Reply("error No valid imu")]
        if command == "sdk?":
            return [Reply("unknown command: sdk?")]
        return default_script()(command, n)

    with FakeDrone(script=script) as drone:
        ch = channel(drone, retries=3)
        try:
            with pytest.raises(CommandRejected) as info:
                ch.send("flip f")
            assert info.value.reply == "error No valid imu" and info.value.command == "flip f"
            with pytest.raises(CommandRejected, match="unknown command"):
                ch.send("sdk?")
            assert ch.stats().rejected == 2
        finally:
            ch.close()
        assert drone.count("sdk?") == 1


def test_replies_from_another_address_are_ignored() -> None:
    def script(command: str, n: int) -> list[Reply]:
        return [Reply("87", delay_s=0.15)] if command == "battery?" else []

    with FakeDrone(script=script) as drone, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.7", 0))
        ch = channel(drone, query_timeout_s=1.0)
        try:
            t = threading.Timer(0.05, lambda: stranger.sendto(b"12", ch.local_addr))
            t.start()
            assert ch.send("battery?") == "87"
            t.join()
            assert ch.stats().foreign_discarded == 1
        finally:
            ch.close()


def test_one_command_in_flight_across_threads() -> None:
    def script(command: str, n: int) -> list[Reply]:
        return [Reply(r.text, delay_s=0.005) for r in default_script()(command, n)]

    with FakeDrone(script=script) as drone:
        ch = channel(drone, query_timeout_s=1.0)
        wrong: list[tuple[str, str]] = []
        expected = {"battery?": "87", "height?": "15dm", "tof?": "801mm"}

        def worker(command: str) -> None:
            for _ in range(15):
                got = ch.send(command)
                if got != expected[command]:
                    wrong.append((command, got))

        threads = [threading.Thread(target=worker, args=(c,)) for c in expected]
        try:
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        finally:
            ch.close()
        assert wrong == []
        # The drone never got a second command before it had answered the first (5 ms later).
        times = [t for t, c in drone.received]
        assert len(times) == 45
        assert min(b - a for a, b in itertools.pairwise(times)) >= 0.004


def test_rc_is_not_blocked_by_a_long_command_in_flight() -> None:
    def script(command: str, n: int) -> list[Reply]:
        if command == "takeoff":
            return [Reply("ok", delay_s=0.6)]
        return default_script()(command, n)

    with FakeDrone(script=script) as drone:
        ch = channel(drone, command_timeout_s=2.0)
        rc = RcSender(ch.send_no_reply, rate_hz=20.0)
        try:
            rc.start()
            t0 = time.monotonic()
            assert ch.send("takeoff") == "ok"
            elapsed = time.monotonic() - t0
            rc.close()
            rc.check()
        finally:
            rc.close()
            ch.close()
        takeoff_t = next(t for t, c in drone.received if c == "takeoff")
        rc_during = [t for t, c in drone.received if c.startswith("rc ") and takeoff_t < t < takeoff_t + 0.55]
    assert elapsed >= 0.55
    assert len(rc_during) >= 7  # ~11 at 20 Hz; the stream kept flowing while takeoff waited


def test_closed_channel_raises() -> None:
    with FakeDrone() as drone:
        ch = channel(drone)
        ch.close()
        with pytest.raises(ChannelClosed):
            ch.send("command")
        with pytest.raises(ChannelClosed):
            ch.send_no_reply("rc 0 0 0 0")


def test_the_late_ok_of_a_retried_command_is_never_taken_as_takeoffs() -> None:
    """The issue's sequence: ``command`` times out, its retry is answered, then the first attempt's late
    ``ok`` arrives; it must not answer the ``takeoff`` sent next."""

    def script(command: str, n: int) -> list[Reply]:
        if command == "command" and n == 1:
            return [Reply("ok", delay_s=0.5)]  # after the 0.2 s timeout, and after the retry's answer
        if command == "takeoff":
            return [Reply("ok", delay_s=1.0)]  # a take-off takes a while
        return default_script()(command, n)

    with FakeDrone(script=script) as drone:
        ch = channel(drone, query_timeout_s=0.2, command_timeout_s=3.0, retries=2)
        try:
            assert ch.send("command") == "ok"  # the retry's own answer
            t0 = time.monotonic()
            assert ch.send("takeoff") == "ok"
            sent = next(t for t, c in drone.received if c == "takeoff")
            assert time.monotonic() - sent >= 0.9  # the answer is takeoff's own, a second after it went out
            assert ch.stats().late_discarded == 1 and time.monotonic() - t0 < 2.5
        finally:
            ch.close()
