"""Reply parsing, repeat-safety and command formatting of the Tello SDK (pure)."""

from __future__ import annotations

import math

import pytest

from tellonav.errors import ReplyParseError
from tellonav.tello import protocol as p


@pytest.mark.parametrize(
    ("reply", "kind"),
    [
        ("ok", p.ReplyKind.OK),
        (" OK\r\n", p.ReplyKind.OK),
        ("error", p.ReplyKind.ERROR),
        ("error No valid imu", p.ReplyKind.ERROR),
        ("out of range", p.ReplyKind.ERROR),
        ("unknown command: sdk?", p.ReplyKind.ERROR),
        ("87", p.ReplyKind.VALUE),
        ("15dm", p.ReplyKind.VALUE),
        ("58~62C", p.ReplyKind.VALUE),
        ("0TQZH77ED00XYZ", p.ReplyKind.VALUE),
    ],
)
def test_classify_reply(reply: str, kind: p.ReplyKind) -> None:
    assert p.classify_reply(reply) is kind


def test_read_replies_convert_to_si() -> None:
    assert p.parse_height_m("15dm") == pytest.approx(1.5)
    assert p.parse_height_m("3") == pytest.approx(0.3)  # bare number: the query's unit, dm
    assert p.parse_tof_m("801mm") == pytest.approx(0.801)
    assert p.parse_tof_m("10cm") == pytest.approx(0.10)
    assert p.parse_duration_s("11s") == 11.0
    assert p.parse_temperature_c("58~62C") == (58.0, 62.0)
    assert p.parse_temperature_c("60C") == (60.0, 60.0)
    assert p.parse_speed_mps("100.0") == pytest.approx(1.0)
    assert p.parse_fraction("87") == pytest.approx(0.87)
    assert p.parse_baro_m("147.94") == pytest.approx(147.94)
    assert p.parse_int("90") == 90
    assert p.parse_sdk_version("20") == "2.0"
    assert p.parse_sdk_version("30") == "3.0"
    roll, pitch, yaw = p.parse_attitude_rad("pitch:3;roll:-1;yaw:45;")
    assert (roll, pitch, yaw) == pytest.approx((math.radians(-1), math.radians(-3), math.radians(-45)))
    accel = p.parse_acceleration_mps2("agx:54.00;agy:28.00;agz:-1004.00;")
    assert accel == pytest.approx((54 * 9.80665e-3, -28 * 9.80665e-3, 1004 * 9.80665e-3))


BAD_READ_REPLIES = {
    p.parse_height_m: ["ok", "15s"],
    p.parse_tof_m: ["58~62C"],
    p.parse_fraction: ["101", "abc"],
    p.parse_duration_s: ["11dm"],
    p.parse_temperature_c: ["11s"],
    p.parse_int: ["9.5"],
    p.parse_attitude_rad: ["pitch:3;roll:1;", "pitch3;roll:1;yaw:2"],
}


@pytest.mark.parametrize(("parser", "reply"), [(f, r) for f, replies in BAD_READ_REPLIES.items() for r in replies])
def test_bad_read_replies_raise(parser, reply: str) -> None:
    with pytest.raises(ReplyParseError):
        parser(reply)


@pytest.mark.parametrize("command", ["command", "streamon", "streamoff", "battery?", "sdk?", "sn?", "speed 50"])
def test_repeat_safe(command: str) -> None:
    assert p.is_repeat_safe(command)


@pytest.mark.parametrize(
    "command",
    ["takeoff", "land", "up 50", "forward 20", "cw 90", "ccw 5", "go 50 0 0 20", "flip f", "curve 1 2 3 4 5 6 7",
     "emergency", "stop", "rc 0 0 0 0", ""],
)  # fmt: skip
def test_movements_are_not_repeat_safe(command: str) -> None:
    assert not p.is_repeat_safe(command)


def test_reply_plausibility_rejects_the_wrong_shape() -> None:
    assert not p.reply_plausible("battery?", "ok")  # a late ok of a movement
    assert p.reply_plausible("battery?", "87")
    assert p.reply_plausible("sn?", "0TQZH77ED00XYZ")
    assert not p.reply_plausible("takeoff", "87")  # a late battery value
    assert not p.reply_plausible("command", "15dm")
    assert p.reply_plausible("takeoff", "ok")
    assert p.reply_plausible("takeoff", "error Motor stop")
    assert p.reply_plausible("battery?", "error")


def test_movement_formatting_in_si_with_sdk_ranges() -> None:
    assert p.format_move("forward", 0.5) == "forward 50"
    assert p.format_move("up", 0.20) == "up 20"
    assert p.format_move("back", 5.0) == "back 500"
    assert p.format_rotate(math.radians(90)) == "ccw 90"  # positive yaw: counter-clockwise (FLU)
    assert p.format_rotate(-math.radians(90)) == "cw 90"
    assert p.format_cw(math.radians(360)) == "cw 360"
    assert p.format_ccw(math.radians(1)) == "ccw 1"
    assert p.format_speed(0.1) == "speed 10"
    assert p.format_speed(1.0) == "speed 100"
    assert p.format_go(1.0, -0.5, 0.25, 0.5) == "go 100 -50 25 50"
    assert p.format_go(0.1, 0.1, 0.21, 0.5) == "go 10 10 21 50"
    assert p.format_curve((0.5, 0.5, 0.0), (1.0, 0.0, 0.0), 0.3) == "curve 50 50 0 100 0 0 30"
    assert p.format_flip("b") == "flip b"


@pytest.mark.parametrize(
    "make",
    [
        lambda: p.format_move("forward", 0.19),
        lambda: p.format_move("forward", 5.01),
        lambda: p.format_move("forward", -0.5),
        lambda: p.format_move("forward", math.nan),
        lambda: p.format_move("sideways", 0.5),
        lambda: p.format_rotate(0.0),
        lambda: p.format_cw(math.radians(361)),
        lambda: p.format_ccw(math.radians(0.4)),
        lambda: p.format_speed(0.09),
        lambda: p.format_speed(1.01),
        lambda: p.format_go(0.1, -0.2, 0.2, 0.5),  # all three inside ±20 cm
        lambda: p.format_go(5.01, 0, 0, 0.5),
        lambda: p.format_go(1.0, 0, 0, 1.5),
        lambda: p.format_curve((0.5, 0.5, 0.0), (1.0, 0.0, 0.0), 0.61),
        lambda: p.format_flip("x"),
        lambda: p.format_rc(math.nan, 0, 0, 0),
        lambda: p.format_rc(0, 0, 0, math.inf),
    ],
)
def test_out_of_range_raises_value_error(make) -> None:
    with pytest.raises(ValueError):
        make()


def test_rc_fractions_are_clamped_to_100() -> None:
    assert p.format_rc(0.0, 0.0, 0.0, 0.0) == p.RC_NEUTRAL
    assert p.format_rc(1.5, -2.0, 0.333, -0.5) == "rc 100 -100 33 -50"
    assert p.format_rc(1.0, -1.0, 0.004, -0.006) == "rc 100 -100 0 -1"
