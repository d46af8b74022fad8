"""The commands share their vocabulary (issue 9): an option several commands take is spelled, checked and
defaulted alike in all of them, and an older spelling still parses (hidden from the help)."""

from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path

import pytest

from slam.cliargs import estimator_settings
from tellonav.bus import DEFAULT_ENDPOINT
from tellonav.cli import build_parser
from tellonav.cliargs import DEFAULT_CAMERA, DEFAULT_SEED, bus_config_from_args, default_log_path, log_path_from_args
from tellonav.errors import ConfigError

# the words each command needs to parse at all
REQUIRED = {
    "sim": [],
    "sim record": ["--course", "c.yaml", "--path", "p.yaml", "--out", "o.mcap"],
    "status": [],
    "record": [],
    "map build": ["in.mcap", "--camera", "cam.yaml", "--map", "m.yaml"],
    "slam": ["--replay", "x.mcap"],
    "control": [],
    "fly": ["--course", "c.yaml"],
    "demo": [],
    "router": [],
}


def parse(command: str, *words: str) -> argparse.Namespace:
    argv = [*command.split(), *REQUIRED[command], *words]
    return build_parser(argv).parse_args(argv)


def test_every_zenoh_command_takes_listen_and_connect_as_often_as_given() -> None:
    for command in ("slam", "control", "fly", "demo", "router"):
        args = parse(command, "--listen", "tcp/127.0.0.1:7500", "--connect", "tcp/127.0.0.1:7501",
                     "--connect", "tcp/127.0.0.1:7502")  # fmt: skip
        assert args.listen == ["tcp/127.0.0.1:7500"], command
        assert args.connect == ["tcp/127.0.0.1:7501", "tcp/127.0.0.1:7502"], command


def test_each_command_keeps_its_default_endpoints() -> None:
    # the service and a router listen; a service told to connect (to a router) listens nowhere
    slam = parse("slam")
    assert bus_config_from_args(slam, listen=(DEFAULT_ENDPOINT,)).listen == (DEFAULT_ENDPOINT,)
    routed = parse("slam", "--connect", "tcp/127.0.0.1:7600")
    assert bus_config_from_args(routed, listen=() if routed.connect else (DEFAULT_ENDPOINT,)).listen == ()
    # the controller connects, and still does when it also listens
    control = bus_config_from_args(parse("control", "--listen", "tcp/127.0.0.1:7601"), connect=(DEFAULT_ENDPOINT,))
    assert (control.listen, control.connect) == (("tcp/127.0.0.1:7601",), (DEFAULT_ENDPOINT,))
    # a router joining another still listens where it would alone
    router = bus_config_from_args(parse("router", "--connect", "tcp/127.0.0.1:7602"), listen=(DEFAULT_ENDPOINT,))
    assert (router.listen, router.connect) == ((DEFAULT_ENDPOINT,), ("tcp/127.0.0.1:7602",))


@pytest.mark.parametrize("command", ["fly", "demo"])
def test_the_old_zenoh_port_spelling_still_parses_as_listen(command: str) -> None:
    assert parse(command, "--zenoh-port", "7491").listen == ["tcp/127.0.0.1:7491"]
    assert parse(command, "--zenoh-port", "7491").listen == parse(command, "--listen", "tcp/127.0.0.1:7491").listen
    help_text = build_parser([command])._subparsers._group_actions[0].choices[command].format_help()  # type: ignore[union-attr]
    assert "--listen" in help_text and "--zenoh-port" not in help_text


def test_seed_defaults_alike() -> None:
    seeds = {command: parse(command).seed for command in ("sim", "sim record", "fly", "demo")}
    assert set(seeds.values()) == {DEFAULT_SEED}, seeds


def test_duration_defaults_alike_and_zero_runs_on() -> None:
    for command in ("slam", "record"):
        assert parse(command).duration == 0.0, command
        assert parse(command, "--duration", "0").duration == 0.0, command
        assert parse(command, "--duration", "2.5").duration == 2.5, command


def test_camera_defaults_to_the_tellos_everywhere() -> None:
    for command in ("sim", "sim record", "slam", "control", "fly", "demo"):
        assert Path(parse(command).camera) == DEFAULT_CAMERA, command
    assert parse("map build").camera == "cam.yaml"  # required there: an offline input has no default camera


def test_map_build_and_slam_share_the_marker_and_estimator_options() -> None:
    shared = (
        "dictionary", "marker_size", "marker_sizes", "border_margin", "origin", "origin_mount", "floor", "bridge_gaps",
        "no_heading", "tof",
    )
    build, slam = vars(parse("map build")), vars(parse("slam"))
    assert {k: build[k] for k in shared} == {k: slam[k] for k in shared}
    words = ["--marker-sizes", "3=0.15", "--origin", "4", "--origin-mount", "wall", "--no-velocity"]
    assert parse("map build", *words).marker_sizes == parse("slam", *words).marker_sizes == {3: 0.15}
    assert (parse("map build").method, parse("slam").method) == ("batch", "isam2")
    # the estimator gets the seconds of dead reckoning as its nanoseconds
    assert estimator_settings(parse("map build", "--bridge-gaps", "0"))["coast_max_ns"] == 0
    assert estimator_settings(parse("slam", "--bridge-gaps", "2.5"))["coast_max_ns"] == 2_500_000_000
    # the state's yaw holds the heading unless told not to, in both
    for command in ("map build", "slam"):
        assert estimator_settings(parse(command))["use_heading"] is True
        assert estimator_settings(parse(command, "--no-heading"))["use_heading"] is False
        # the ToF height only when asked, and only over a floor origin's floor
        assert estimator_settings(parse(command))["use_tof"] is False
        assert estimator_settings(parse(command, "--tof"))["use_tof"] is True
        with pytest.raises(ConfigError, match=r"--tof.*--origin-mount floor"):
            estimator_settings(parse(command, "--tof", "--origin-mount", "wall"))


@pytest.mark.parametrize("words", [[], ["--drone", "127.0.0.1", "--replay", "x.mcap"]])
def test_slam_takes_exactly_one_source(words: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["slam", *words]
    with pytest.raises(SystemExit) as e:
        build_parser(argv).parse_args(argv)
    assert e.value.code == 2
    assert "--drone" in capsys.readouterr().err
    assert parse("slam").replay == "x.mcap"
    argv = ["slam", "--drone", "127.0.0.1"]
    assert build_parser(argv).parse_args(argv).drone == "127.0.0.1"


def test_default_logs_are_named_alike() -> None:
    now = dt.datetime(2026, 12, 13, 11, 45, 22, tzinfo=dt.UTC)
    assert default_log_path("slam", now) == Path("logs/20261213T114522Z-slam.mcap")
    for command in ("slam", "control"):
        assert log_path_from_args(parse(command, "--no-log"), command) is None
        assert log_path_from_args(parse(command, "--log", "x.mcap"), command) == Path("x.mcap")
        default = log_path_from_args(parse(command), command)
        assert default is not None and default.parent == Path("logs") and default.name.endswith(f"-{command}.mcap")
