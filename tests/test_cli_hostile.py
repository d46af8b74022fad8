"""Hostile and absurd input (issue 8): every bad number, address or file given to any ``tellonav`` command
ends in one clear line on stderr naming the option, or the file, line and field, with a non-zero exit, and
never a traceback or a hang.

Each row runs ``python -m tellonav.cli ...`` as its own process. Nearly all of them fail while parsing
arguments or reading files, before any socket, server or zenoh session opens; every drone address in them
is a loopback one (127.0.0.15x), so even a row that unexpectedly got further would talk to nobody. The
rows run two at a time (a two-core machine) in one module fixture; each parametrized test judges one row.
The last test runs a service: ``slam --replay LOG --duration 1e9`` ends with the log, not 31 years later.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, free_tcp_port, map_text

TIMEOUT_S = 15.0  # a row that takes longer is a hang (each needs 0.1-1 s, more on a loaded machine)

GOOD_CAMERA = """image_width: 960
image_height: 720
camera_name: tello
camera_matrix: {rows: 3, cols: 3, data: [921.17, 0.0, 459.9, 0.0, 919.02, 351.24, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [-0.0335, 0.1052, 0.0013, -0.0066, 0.0]}
body_T_cam: {translation_m: [0.045, 0.0, 0.01], tilt_down_deg: 10.5}
"""

GOOD_COURSE = """format: tellonav-course/1
name: hostile
dictionary: DICT_7X7_100
marker_size_m: 0.0957
origin_id: 1
end_id: 50
room: {min_m: [-2.0, -2.0, 0.0], max_m: [2.0, 2.0, 2.5]}
start: {position_m: [0.0, -1.0, 0.0], yaw_deg: 90}
markers:
  - {id: 1, position_m: [0.0, 0.0, 0.0], rpy_deg: [0, 0, 0]}
  - {id: 2, position_m: [0.5, 0.0, 0.0], rpy_deg: [0, 0, -10]}
  - {id: 50, position_m: [1.0, 0.0, 0.0], rpy_deg: [0, 0, -90]}
"""

GOOD_PATH = """format: tellonav-path/1
speed_mps: 0.3
yaw_rate_deg_s: 30
waypoints:
  - {position_m: [0.0, -0.5, 0.4], yaw_deg: 90, hold_s: 0.5}
  - {position_m: [0.5, -0.5, 0.4]}
"""

_COV = "[" + ", ".join(["0.0"] * 36) + "]"
GOOD_MAP = map_text(0.0, 0.5)
GOOD = {"camera": GOOD_CAMERA, "course": GOOD_COURSE, "path": GOOD_PATH, "map": GOOD_MAP}
WHAT = {"camera": "camera file", "course": "course file", "path": "path file", "map": "map file"}
HUGE_INT = "9" * 400  # a YAML integer too large for a float


def _edit(kind: str, old: str, new: str) -> str:
    text = GOOD[kind]
    assert old in text, f"fixture edit of the good {kind}: {old!r} is not in it"
    return text.replace(old, new, 1)


# Bad files of every kind: name -> (content, what the line says after the file's name). "dir" is a
# directory and "missing" a path that does not exist. {what} is the kind's word ("course file").
COMMON_FILES: dict[str, tuple[str | bytes | None, str]] = {
    "nonutf8": (b"name: caf\xe9\nformat: x\n", ":1: the {what} is not UTF-8 text (byte 0xe9 at offset 9)"),
    "binary": (bytes(range(256)) * 8, ":2: the {what} is not UTF-8 text (byte 0x80 at offset 128)"),
    "nul": (b"format: x\n\x00\x00\x00\n", ":2: not valid YAML: control character #x0000"),
    "empty": (b"", ":1: (top level): the file is empty"),
    "toplist": ("- 1\n- 2\n", ":1: (top level): expected a mapping, got a list"),
    "scalar": ("just some words\n", ":1: (top level): expected a mapping, got text"),
    "deep": ("a: " + "[" * 600 + "]" * 600 + "\n", ": not valid YAML: nested too deeply"),
    "dir": (None, ": cannot read the {what}: it is a directory"),
    "missing": (None, ": cannot read the {what}: No such file or directory"),
}

# Bad files that are one edit of a good file, a row each: kind | name | the text of the good file -> what
# replaces it (Python string literals) | what the line says after the file's name.
EDIT_ROWS = r"""
camera | wrongtype | "camera_matrix: {rows: 3, cols: 3, data:" -> "camera_matrix: hello\nx: {data:" | :4: camera_matrix: expected a list of numbers (got 'hello')
camera | fx_nan | "[921.17," -> "[.nan," | :4: camera_matrix.data: expected a finite number
camera | fx_huge | "[921.17," -> "[1.0e+308," | :4: camera_matrix: fx must be a finite number in [1, 100000] px, got 1e+308
camera | fx_negative | "[921.17," -> "[-921.17," | :4: camera_matrix: focal lengths must be > 0
camera | cx_outside | "459.9," -> "45990.0," | :4: camera_matrix: cx must be a finite number in [0, 960] px (inside the 960x720 image), got 45990
camera | width_negative | "image_width: 960" -> "image_width: -5" | :1: image_width: must be a whole number in 0..20000 px, got -5
camera | width_text | "image_width: 960" -> "image_width: wide" | :1: image_width: expected a whole number (got 'wide')
camera | dist_huge | "[-0.0335," -> "[1.0e+300," | :6: distortion_coefficients: every coefficient must be a finite number in [-1000, 1000], got 1e+300
camera | matrix_short | "0.0, 0.0, 1.0]}" -> "0.0, 0.0]}" | :4: camera_matrix: expected 3x3 = 9 numbers, got 8
camera | tilt_huge | "tilt_down_deg: 10.5" -> "tilt_down_deg: 1.0e+9" | :7: body_T_cam.tilt_down_deg: must be a finite number in [-90, 90] degrees, got 1e+09
camera | mount_far | "[0.045, 0.0, 0.01]" -> "[450.0, 0.0, 0.01]" | :7: body_T_cam.translation_m: every number must be a finite number in [-1, 1] m, got 450
course | dupkey | "origin_id: 1\n" -> "origin_id: 1\norigin_id: 2\n" | :6: not valid YAML: duplicate key 'origin_id' (first on line 5)
course | wrongtype | "markers:\n" -> "markers: 5\nx:\n" | :9: markers: expected a list, got a number
course | id_text | "{id: 2," -> "{id: two," | :11: markers[1].id: expected a whole number (got 'two')
course | no_origin | "origin_id: 1\n" -> "" | :1: origin_id: required field is missing
course | origin_absent | "origin_id: 1\n" -> "origin_id: 7\n" | :5: origin_id: marker 7 is not in
course | no_room | "room: {min_m" -> "rooms: {min_m" | :1: room: required section is missing
course | size_1e300 | "marker_size_m: 0.0957" -> "marker_size_m: 1.0e+300" | :4: marker_size_m: must be a finite number in [0.01, 2] m, got 1e+300
course | size_tiny | "marker_size_m: 0.0957" -> "marker_size_m: 0.001" | :4: marker_size_m: must be a finite number in [0.01, 2] m, got 0.001
course | size_negative | "[0.5, 0.0, 0.0], rpy" -> "[0.5, 0.0, 0.0], size_m: -0.1, rpy" | :11: markers[1].size_m: must be > 0, got -0.1
course | size_marker_huge | "[0.5, 0.0, 0.0], rpy" -> "[0.5, 0.0, 0.0], size_m: 1.0e+300, rpy" | :11: markers[1].size_m: must be a finite number in [0.01, 2] m, got 1e+300
course | position_inf | "[0.5, 0.0, 0.0]" -> "[.inf, 0.0, 0.0]" | :11: markers[1].position_m: expected a finite
course | outside_room | "[0.5, 0.0, 0.0]" -> "[9.5, 0.0, 0.0]" | :11: markers[1].position_m: [9.5, 0, 0] is outside the room ([-2, -2, 0]..[2, 2, 2.5] m)
course | below_floor | "[0.5, 0.0, 0.0]" -> "[0.5, 0.0, -3.0]" | :11: markers[1].position_m: [0.5, 0, -3] is outside the room
course | start_below_floor | "[0.0, -1.0, 0.0], yaw" -> "[0.0, -1.0, -0.5], yaw" | :8: start.position_m: z = -0.5 m is below the floor (z = 0 m)
course | start_outside | "[0.0, -1.0, 0.0], yaw" -> "[0.0, -7.0, 0.0], yaw" | :8: start.position_m: [0, -7, 0] is outside the room
course | start_yaw_huge | "yaw_deg: 90}" -> "yaw_deg: 1.0e+300}" | :8: start.yaw_deg: must be a finite number in [-360, 360] degrees, got 1e+300
course | rpy_nan | "[0, 0, -10]" -> "[0, .nan, -10]" | :11: markers[1].rpy_deg: expected a finite number
course | quaternion | "rpy_deg: [0, 0, -10]" -> "orientation_xyzw: [0, 0, 0, 3]" | :11: markers[1].orientation_xyzw: quaternion must have unit norm
course | unknown_type | "{id: 2, position_m" -> "{id: 2, type: spiral, position_m" | :11: marker 2: unknown type 'spiral' (markers[1].type must be one of the target table's: origin, right_sideways, left_sideways, rotate_right_corner_1
course | type_number | "{id: 2, position_m" -> "{id: 2, type: 7, position_m" | :11: markers[1].type: expected text
course | room_huge | "max_m: [2.0, 2.0, 2.5]" -> "max_m: [1.0e+308, 2.0, 2.5]" | :7: room.max_m: every number must be a finite number in [-1000, 1000] m, got 1e+308
course | room_flat | "max_m: [2.0, 2.0, 2.5]" -> "max_m: [2.0, 2.0, 0.01]" | :7: room: the room must be at least 0.5 m on every side, got [4, 4, 0.01] m
course | room_inverted | "max_m: [2.0, 2.0, 2.5]" -> "max_m: [2.0, -3.0, 2.5]" | :7: room: min_m must be below max_m on every axis
course | id_outside_dict | "{id: 2," -> "{id: 100," | :11: markers[1].id: id 100 is not in DICT_7X7_100 (0..99)
course | id_twice | "{id: 2," -> "{id: 1," | :11: markers[1].id: id 1 appears twice
course | end_absent | "end_id: 50" -> "end_id: 49" | :6: end_id: marker 49 is not in the course
course | bad_dictionary | "DICT_7X7_100" -> "DICT_99X99_1" | :3: dictionary: unknown dictionary 'DICT_99X99_1'
map | dupkey | "origin_id: 1\n" -> "origin_id: 1\norigin_id: 1\n" | :5: not valid YAML: duplicate key 'origin_id' (first on line 4)
map | wrongtype | "markers:\n" -> "markers: {a: 1}\nx:\n" | :5: markers: expected a list, got a mapping
map | id_outside_dict | "  - id: 2\n" -> "  - id: 100\n" | :11: markers[1].id: id 100 is not in DICT_7X7_100
map | id_negative | "  - id: 2\n" -> "  - id: -2\n" | :11: markers[1].id: must be >= 0, got -2
map | origin_outside_dict | "origin_id: 1" -> "origin_id: 5000" | :4: origin_id: id 5000 is not in DICT_7X7_100
map | size_huge | "size_m: 0.0957\n    position_m: [0.5" -> "size_m: 1.0e+308\n    position_m: [0.5" | :12: markers[1].size_m: must be a finite number in [0.01, 2] m, got 1e+308
map | size_zero | "size_m: 0.0957\n    position_m: [0.5" -> "size_m: 0.0\n    position_m: [0.5" | :12: markers[1].size_m: must be > 0, got 0.0
map | position_huge | "[0.5, 0.0, 0.0]" -> "[1.0e+308, 0.0, 0.0]" | :13: markers[1].position_m: every number must be a finite number in [-1000, 1000] m, got 1e+308
map | position_nan | "[0.5, 0.0, 0.0]" -> "[.nan, 0.0, 0.0]" | :13: markers[1].position_m: expected a finite
map | quaternion | "[0.0, 0.0, 0.0, 1.0]" -> "[0.0, 0.0, 0.0, 2.0]" | :9: markers[0].orientation_xyzw: must be a unit
map | wrong_format | "tellonav-map/1" -> "tellonav-map/9" | :1: format: expected 'tellonav-map/1'
path | wrongtype | "waypoints:\n" -> "waypoints: 5\nx:\n" | :4: waypoints: expected a list, got a number
path | speed_tiny | "speed_mps: 0.3" -> "speed_mps: 1.0e-300" | :2: speed_mps: must be a finite number in [0.01, 10] m/s, got 1e-300
path | speed_inf | "speed_mps: 0.3" -> "speed_mps: .inf" | :2: speed_mps: expected a finite number
path | hold_negative | "hold_s: 0.5" -> "hold_s: -1" | :5: waypoints[0].hold_s: must be a finite number in [0, 1800] s, got -1
path | hold_huge | "hold_s: 0.5" -> "hold_s: 1.0e+300" | :5: waypoints[0].hold_s: must be a finite number in [0, 1800] s, got 1e+300
path | position_nan | "[0.5, -0.5, 0.4]" -> "[.nan, -0.5, 0.4]" | :6: waypoints[1].position_m: expected a finite
path | outside_room | "[0.5, -0.5, 0.4]" -> "[50.0, -0.5, 0.4]" | :6: waypoints[1].position_m: [50.0, -0.5, 0.4] is outside the room
"""  # noqa: E501

# The other bad files of each kind: name -> (content, what the line says after the file's name).
OTHER_FILES: dict[str, dict[str, tuple[str, str]]] = {
    "camera": {
        "truncated": (GOOD_CAMERA[: GOOD_CAMERA.index("camera_matrix") + 40], ":4: not valid YAML: expected the"),
        "dupkey": (
            GOOD_CAMERA + "image_width: 640\n",
            ":8: not valid YAML: duplicate key 'image_width' (first on line 1)",
        ),
        "nomatrix": ("image_width: 960\n", ":1: (top level): required field 'camera_matrix' is missing"),
        "fx_hugeint": (
            _edit("camera", "[921.17,", f"[{HUGE_INT},"),
            ":4: camera_matrix.data: expected a finite number, got one too large for a float",
        ),
    },
    "course": {
        "truncated": (
            GOOD_COURSE[: GOOD_COURSE.index("  - {id: 2") + 20],
            ":11: not valid YAML: expected ',' or '}', but got '<stream end>'",
        ),
        "position_hugeint": (
            _edit("course", "[0.5, 0.0, 0.0]", f"[{HUGE_INT}, 0.0, 0.0]"),
            ":11: markers[1].position_m: expected a finite number, got one too large for a float",
        ),
        "no_markers": (
            GOOD_COURSE[: GOOD_COURSE.index("markers:")] + "markers: []\n",
            ":9: markers: a course needs at least one marker",
        ),
    },
    "map": {
        "truncated": (
            GOOD_MAP[: GOOD_MAP.index("  - id: 2") + 30],
            ":11: markers[1].position_m: required field is missing",
        ),
        "no_markers": (GOOD_MAP[: GOOD_MAP.index("markers:")], ":1: markers: required list is missing"),
        "covariance_huge": (
            _edit("map", f"covariance: {_COV}\n  - id: 2", f"covariance: [{', '.join(['1.0e+300'] * 36)}]\n  - id: 2"),
            ":10: markers[0].covariance: every number must be a finite number in [-1e+12, 1e+12], got 1e+300",
        ),
    },
    "path": {
        "truncated": (GOOD_PATH[:-12], ":6: not valid YAML: expected the node content"),
        "dupkey": (GOOD_PATH + "speed_mps: 0.5\n", ":7: not valid YAML: duplicate key 'speed_mps' (first on line 2)"),
        "no_waypoints": (
            GOOD_PATH[: GOOD_PATH.index("waypoints:")] + "waypoints: []\n",
            ":4: waypoints: a path needs at least one waypoint",
        ),
    },
}


def _specific_files() -> dict[str, dict[str, tuple[str, str]]]:
    """Every kind's bad files: OTHER_FILES and the edits of EDIT_ROWS."""
    files = {kind: dict(others) for kind, others in OTHER_FILES.items()}
    for line in EDIT_ROWS.strip().splitlines():
        kind, name, edit, expect = line.split(" | ", 3)
        old, new = (ast.literal_eval(text) for text in edit.split(" -> "))
        files[kind][name] = (_edit(kind, old, new), expect)
    return files


SPECIFIC_FILES = _specific_files()

# The command each kind of file is handed to (the file's path goes last), and others that read it too,
# which get the classes of ALSO_CLASSES.
READERS = {
    "camera": "control --drone 127.0.0.151 --check-course --course {course} --camera",
    "course": "control --drone 127.0.0.151 --check-course --course",
    "path": "sim record --course {course} --out {out}/p.mcap --path",
    "map": "map export --format json",
}
ALSO_READERS = {
    "camera": [
        "sim --course {course} --camera",
        "sim record --course {course} --path {path} --out {out}/c.mcap --camera",
        "map build {image} --map {out}/m.yaml --camera",
        "slam --replay {course} --no-log --listen tcp/127.0.0.1:{port} --camera",
        "fly --course {course} --address 127.0.0.152 --listen tcp/127.0.0.1:{port} --camera",
    ],
    "course": [
        "sim --course",
        "sim record --path {path} --out {out}/s.mcap --course",
        "fly --address 127.0.0.152 --listen tcp/127.0.0.1:{port} --course",
        "demo --address 127.0.0.153 --zenoh-port {port} --course",
    ],
    "map": ["slam --replay {course} --no-log --listen tcp/127.0.0.1:{port} --map"],
}
ALSO_CLASSES = ("binary",)

# Bad options: name | what the one line on stderr contains | the command line (MACROS spelled out). Issue 8's
# findings come first.
MACROS = {
    "@slam": "slam --replay {course} --no-log --listen tcp/127.0.0.1:{port}",
    "@build": "map build {image} --camera {camera} --map {out}/m.yaml",
    "@record": "sim record --course {course} --path {path} --out {out}/r.mcap",
    "@fly": "fly --course {course} --address 127.0.0.157 --listen tcp/127.0.0.1:{port}",
    "@sim": "sim --course {course}",
}
OPTION_ROWS = """
sim-fps-nan | --fps: must be a finite number in [1, 120] frames/s, got nan | @sim --fps nan
sim-fps-inf | --fps: must be a finite number in [1, 120] frames/s, got inf | @sim --fps inf
sim-fps-huge | --fps: must be a finite number in [1, 120] frames/s, got 1e308 | @sim --fps 1e308
sim-fps-tiny | --fps: must be a finite number in [1, 120] frames/s | @sim --fps 1e-300
sim-time-scale-nan | --time-scale: must be a finite number in [0.05, 20] simulated s per wall s | @sim --time-scale nan
sim-time-scale-inf | --time-scale: must be a finite number in [0.05, 20] | @sim --time-scale inf
sim-time-scale-tiny | --time-scale: must be a finite number in [0.05, 20] | @sim --time-scale 1e-300
sim-seed-negative | --seed: must be a whole number in 0..4294967295, got -1 | @sim --seed -1
sim-seed-fraction | --seed: must be a whole number in 0..4294967295, got '1.5' | @sim --seed 1.5
sim-video-latency-nan | --video-latency-s: must be a finite number in [0, 10] s, got nan | @sim --video-latency-s nan
sim-noise-huge | --noise: must be a finite number in [0, 50] grey levels, got 1e308 | @sim --noise 1e308
sim-truth-hz-zero | --truth-hz: must be a finite number in [1, 1000] Hz, got 0 | @sim --truth-hz 0
sim-blur-huge | --blur: must be a finite number in [0, 20] px, got 1e6 | @sim --blur 1e6
sim-motion-blur-huge | --motion-blur: must be a finite number in [0, 100] px | @sim --motion-blur 1e9
sim-exposure-inf | --exposure: must be a finite number in [0.1, 4] | @sim --exposure inf
sim-battery | --battery: must be a finite number in [0, 100] %, got 101 | @sim --battery 101
sim-flight-minutes | --flight-minutes: must be a finite number in [0.5, 600] min, got 0 | @sim --flight-minutes 0
sim-keyframe | --keyframe-interval: must be a whole number in 1..600 frames, got 0 | @sim --keyframe-interval 0
sim-address-300 | --address: '127.0.0.300' is not an IPv4 address | @sim --address 127.0.0.300
sim-address-real | --address: must be a loopback address in 127.0.0.0/8, got 192.168.10.1 | @sim --address 192.168.10.1
sim-cmd-port | --cmd-port: must be a whole number in 0..65535, got 70000 | @sim --cmd-port 70000
sim-state-port | --state-port: must be a whole number in 1..65535, got 0 | @sim --state-port 0
sim-loss-nan | --loss: must be a finite number in [0, 1] (a probability), got nan | @sim --loss nan
sim-loss-channel | --loss: unknown channel 'bogus' | @sim --loss bogus=0.1
sim-loss-twice | --loss: channel 'state' is given twice | @sim --loss state=0.1,state=0.2
sim-stray-prob | --stray-prob: must be a finite number in [0, 1] (a probability), got 1.5 | @sim --stray-prob 1.5
sim-late-prob | --late-prob: must be a finite number in [0, 1] | @sim --late-prob nan
sim-late-ms | --late-ms: must be a finite number in [0, 10000] ms, got 1e308 | @sim --late-ms 1e308
sim-no-course | tellonav sim: --course FILE is required to serve | sim --fps 30
sim-truth-csv-dir | --truth-csv: cannot write {dir} | @sim --truth-csv {dir}
sim-unknown-option | unrecognized arguments: --warp=9 | @sim --warp=9
sim-course-as-camera | {course}:1: (top level): required field 'camera_matrix' is missing | @sim --camera {course}
sim-record-fps | --fps: must be a finite number in [1, 120] frames/s, got inf | @record --fps inf
sim-record-seed | --seed: must be a whole number in 0..4294967295, got -1 | @record --seed -1
sim-record-supersample | --supersample: invalid choice: 9 | @record --supersample 9
sim-record-missing | the following arguments are required: --path, --out | sim record --course {course}

status-drone-300 | --drone: '127.0.0.300' is not an IPv4 address | status --drone 127.0.0.300
status-timeout-zero | --timeout: must be a finite number in (0, 60] s, got 0 | status --drone 127.0.0.154 --timeout 0
status-timeout-nan | --timeout: must be a finite number in (0, 60] s, got nan | status --drone 127.0.0.154 --timeout nan
status-timeout-inf | --timeout: must be a finite number in (0, 60] s, got inf | status --drone 127.0.0.154 --timeout inf
status-state-port | --state-port: must be a whole number in 0..65535, got 65536 | status --drone 127.0.0.154 --state-port 65536
status-local-ip | --local-ip: 'here' is not an IPv4 address (like 127.0.0.1 or 192.168.10.1) or auto | status --drone 127.0.0.154 --local-ip here
record-duration-inf | --duration: must be a finite number in [0, 1e+09] s, got inf | record --drone 127.0.0.154 --duration inf
record-duration-nan | --duration: must be a finite number in [0, 1e+09] s, got nan | record --drone 127.0.0.154 --duration nan
record-drone | --drone: '300.1.1.1' is not an IPv4 address | record --drone 300.1.1.1

slam-marker-size-inf | --marker-size: must be a finite number in [0.01, 2] m, got inf | @slam --marker-size inf
slam-marker-sizes-twice | --marker-sizes: id 3 is given twice (3=0.1 and 3=0.2) | @slam --marker-sizes 3=0.1,3=0.2
slam-marker-sizes-inf | --marker-sizes: size of id 3 must be a finite number in [0.01, 2] m, got inf | @slam --marker-sizes 3=inf
slam-marker-sizes-id | --marker-sizes: marker 500 is not in DICT_7X7_100 (0..99) | @slam --marker-sizes 500=0.1
slam-duration-inf | --duration: must be a finite number in [0, 1e+09] s, got inf | @slam --duration inf
slam-duration-nan | --duration: must be a finite number in [0, 1e+09] s, got nan | @slam --duration nan
slam-duration-huge | --duration: must be a finite number in [0, 1e+09] s, got 1e300 | @slam --duration 1e300
slam-origin-outside | --origin: marker 500 is not in DICT_7X7_100 (0..99) | @slam --origin 500
slam-border-margin-nan | --border-margin: must be a finite number in [0, 0.25] of the image's width and height, got nan | @slam --border-margin nan
slam-dictionary | --dictionary: unknown dictionary 'DICT_BOGUS' | @slam --dictionary DICT_BOGUS
slam-name | --name: drone name 'a/b' | @slam --name a/b
slam-listen | --listen: 'nowhere' is not a zenoh endpoint | @slam --listen nowhere
slam-connect-port | --connect: port 99999 of 'tcp/127.0.0.1:99999' must be a whole number in 0..65535 | @slam --connect tcp/127.0.0.1:99999
slam-drone | --drone: '999.0.0.1' is not an IPv4 address | slam --drone 999.0.0.1
slam-no-source | one of the arguments --drone --replay is required | slam --no-log
slam-two-sources | --drone: not allowed with argument --replay | slam --replay {course} --drone 127.0.0.155 --no-log
slam-replay-missing | --replay: {out}/none.mcap: no such file | slam --replay {out}/none.mcap --no-log
slam-replay-dir | --replay: {dir}: a directory | slam --replay {dir} --no-log
slam-replay-garbage | {out}/garbage.mcap: not an MCAP flight log (no MCAP magic at its start) | slam --replay {out}/garbage.mcap --no-log --listen tcp/127.0.0.1:{port2}
slam-replay-empty | {out}/empty.mcap: not an MCAP flight log (empty file) | slam --replay {out}/empty.mcap --no-log --listen tcp/127.0.0.1:{port3}
slam-map-nonutf8 | {map_nonutf8}:1: the map file is not UTF-8 text | @slam --map {map_nonutf8}

build-fps-inf | --fps: must be a finite number in [0.01, 1000] frames/s, got inf | @build --fps inf
build-fps-tiny | --fps: must be a finite number in [0.01, 1000] frames/s, got 1e-300 | @build --fps 1e-300
build-fps-nan | --fps: must be a finite number in [0.01, 1000] frames/s, got nan | @build --fps nan
build-marker-size-inf | --marker-size: must be a finite number in [0.01, 2] m, got inf | @build --marker-size inf
build-marker-sizes-twice | --marker-sizes: id 3 is given twice | @build --marker-sizes 3=0.1,3=0.2
build-origin | --origin: marker 100 is not in DICT_7X7_100 (0..99) | @build --origin 100
build-border-margin-big | --border-margin: must be a finite number in [0, 0.25] of the image's width and height, got 0.5 | @build --border-margin 0.5
build-border-margin-negative | --border-margin: must be a finite number in [0, 0.25] of the image's width and height, got -0.01 | @build --border-margin -0.01
build-bridge-gaps-negative | --bridge-gaps: must be a finite number in [0, 30] s, got -1 | @build --bridge-gaps -1
slam-bridge-gaps-inf | --bridge-gaps: must be a finite number in [0, 30] s, got inf | @slam --bridge-gaps inf
build-dictionary | --dictionary: unknown dictionary 'DICT_6X6_7' | @build --dictionary DICT_6X6_7
build-map-dir | --map: {dir} is a directory, not a file to write | map build {image} --camera {camera} --map {dir}
build-map-nofolder | --map: {out}/no/m.yaml: the folder {out}/no does not exist | map build {image} --camera {camera} --map {out}/no/m.yaml
build-trajectory-dir | --trajectory: {dir} is a directory | @build --trajectory {dir}
build-input-missing | {out}/missing.mp4: no such file or folder | map build {out}/missing.mp4 --camera {camera} --map {out}/m.yaml
build-input-video | {out}/garbage.mp4: cannot open the video | map build {out}/garbage.mp4 --camera {camera} --map {out}/m.yaml
build-input-image | {out}/garbage.png: cannot read the image | map build {out}/garbage.png --camera {camera} --map {out}/m.yaml
build-input-csv-binary | {out}/garbage.csv: cannot read the CSV | map build {out}/garbage.csv --camera {camera} --map {out}/m.yaml
build-input-csv-empty | {out}/empty.csv: no detections | map build {out}/empty.csv --camera {camera} --map {out}/m.yaml
build-input-csv-nan | {out}/nan.csv:2: corners: must be finite | map build {out}/nan.csv --camera {camera} --map {out}/m.yaml
build-input-csv-short | {out}/short.csv:2: expected 10 comma-separated fields | map build {out}/short.csv --camera {camera} --map {out}/m.yaml
build-input-log | {out}/garbage.mcap: not an MCAP flight log | map build {out}/garbage.mcap --camera {camera} --map {out}/m.yaml
build-input-suffix | {out}/notes.txt: unknown input type '.txt' | map build {out}/notes.txt --camera {camera} --map {out}/m.yaml
build-input-emptydir | {out}/emptydir: the folder has no images | map build {out}/emptydir --camera {camera} --map {out}/m.yaml
export-format | --format: invalid choice: 'csv' | map export {map} --format csv
export-out-dir | --out: {dir} is a directory | map export {map} --format json --out {dir}

control-latency-nan | --video-latency-s: must be a finite number in [0, 10] s, got nan | control --drone 127.0.0.156 --video-latency-s nan
control-latency-over-max | --video-latency-s: must be within 0..3.0 s (max_latency_s of | control --drone 127.0.0.156 --video-latency-s 5
control-wait-zero | --wait-s: must be a finite number in (0, 3600] s, got 0 | control --drone 127.0.0.156 --wait-s 0
control-drone | --drone: 'drone' is not an IPv4 address | control --drone drone
control-cmd-port | --cmd-port: must be a whole number in 1..65535, got 0 | control --drone 127.0.0.156 --cmd-port 0
control-local-ip | --local-ip: '1.2.3' is not an IPv4 address | control --drone 127.0.0.156 --local-ip 1.2.3
control-connect | --connect: 'tcp/127.0.0.1' is not a zenoh endpoint | control --drone 127.0.0.156 --connect tcp/127.0.0.1
control-name | --name: drone name 'x*' | control --drone 127.0.0.156 --name x*
control-check-no-course | --check-course needs --course FILE | control --drone 127.0.0.156 --check-course
control-config-nonutf8 | {course_nonutf8}:1: the control file is not UTF-8 text | control --drone 127.0.0.156 --check-course --course {course} --config {course_nonutf8}
control-targets-binary | {map_binary}:2: the target table is not UTF-8 text | control --drone 127.0.0.156 --check-course --course {course} --targets {map_binary}
control-targets-dir | {dir}: cannot read the target table: it is a directory | control --drone 127.0.0.156 --check-course --course {course} --targets {dir}

fly-fps | --fps: must be a finite number in [1, 120] frames/s, got inf | @fly --fps inf
fly-seed | --seed: must be a whole number in 0..4294967295, got -1 | @fly --seed -1
fly-battery | --battery: must be a finite number in [0, 100] %, got 200 | @fly --battery 200
fly-flight-minutes | --flight-minutes: must be a finite number in [0.5, 600] min, got 0 | @fly --flight-minutes 0
fly-latency | --video-latency-s: must be a finite number in [0, 10] s, got nan | @fly --video-latency-s nan
fly-timeout | --timeout-s: must be a finite number in (0, 86400] s, got inf | @fly --timeout-s inf
fly-zenoh-port | --zenoh-port: must be a whole number in 1..65535, got 70000 | fly --course {course} --address 127.0.0.157 --zenoh-port 70000
fly-address-real | --address: must be a loopback address in 127.0.0.0/8, got 192.168.10.1 | fly --course {course} --zenoh-port {port} --address 192.168.10.1
fly-address-300 | --address: '127.0.0.300' is not an IPv4 address | fly --course {course} --zenoh-port {port} --address 127.0.0.300
fly-drone | --drone: 'my-tello' is not an IPv4 address | fly --course {course} --zenoh-port {port} --drone my-tello
fly-connect | --connect: 'router' is not a zenoh endpoint | fly --course {course} --address 127.0.0.157 --connect router
fly-listen | --listen: 'nowhere' is not a zenoh endpoint | fly --course {course} --address 127.0.0.157 --listen nowhere
fly-name | --name: drone name 'a/b' | @fly --name a/b
fly-course-no-floor | {course_size_1e300}:4: marker_size_m: must be a finite number in [0.01, 2] m | fly --course {course_size_1e300} --no-floor --address 127.0.0.157 --listen tcp/127.0.0.1:{port}
demo-fps | --fps: must be a finite number in [1, 120] frames/s, got 1e-300 | demo --fps 1e-300
demo-seed | --seed: must be a whole number in 0..4294967295, got -3 | demo --seed -3

log-info-garbage | {out}/garbage.mcap: not an MCAP flight log (no MCAP magic at its start) | log info {out}/garbage.mcap
log-info-empty | {out}/empty.mcap: not an MCAP flight log (empty file) | log info {out}/empty.mcap
log-info-dir | {dir}: cannot open the flight log | log info {dir}
log-recover-missing | {out}/none.mcap: cannot open the flight log | log recover {out}/none.mcap --out {out}/fixed.mcap

router-listen | --listen: port 99999 of 'tcp/127.0.0.1:99999' must be a whole number in 0..65535 | router --listen tcp/127.0.0.1:99999
router-connect | --connect: 'zenoh' is not a zenoh endpoint | router --connect zenoh
unknown-command | invalid choice: 'hover' | hover
unknown-top-option | unrecognized arguments: --bogus | -v --bogus
"""  # noqa: E501


def _fill(text: str, files: dict[str, str]) -> str:
    """``text`` with each ``{name}`` of ``files`` replaced by its value (other braces stay as they are)."""
    return re.sub(r"\{(\w+)\}", lambda m: files.get(m[1], m[0]), text)


@dataclass(frozen=True)
class Row:
    args: tuple[str, ...]  # with {placeholders} for the fixture's files
    expect: str  # what the one line on stderr must contain


def _rows() -> dict[str, Row]:
    rows: dict[str, Row] = {}

    def add(name: str, expect: str, command: str) -> None:
        assert name not in rows, f"two rows named {name}"
        for macro, text in MACROS.items():
            command = command.replace(macro, text)
        rows[name] = Row(tuple(shlex.split(command)), expect)

    for line in OPTION_ROWS.strip().splitlines():
        if line.strip():
            name, expect, command = (part.strip() for part in line.split(" | "))
            add(name, expect, command)
    for kind, specific in SPECIFIC_FILES.items():
        for name, (_, expect) in {**COMMON_FILES, **specific}.items():
            placeholder = f"{{{kind}_{name}}}"
            line = placeholder + expect.replace("{what}", WHAT[kind])
            add(f"{kind}-{name}", line, f"{READERS[kind]} {placeholder}")
            if name in ALSO_CLASSES:
                for command in ALSO_READERS.get(kind, []):
                    add(f"{kind}-{name}-{command.split(' --')[0].replace(' ', '-')}", line, f"{command} {placeholder}")
    return rows


ROWS = _rows()


def _write_files(d: Path) -> dict[str, str]:
    """Every file the rows name, under ``d``; returns the placeholders' values."""
    import cv2

    files: dict[str, str] = {"out": str(d), "dir": str(d / "a_directory")}
    ports: set[int] = set()
    while len(ports) < 3:  # one for each row that opens a zenoh session (two run at once)
        ports.add(free_tcp_port())
    files.update(zip(("port", "port2", "port3"), map(str, sorted(ports)), strict=True))
    (d / "a_directory").mkdir()
    for kind, specific in SPECIFIC_FILES.items():
        (d / f"{kind}.yaml").write_text(GOOD[kind])
        files[kind] = str(d / f"{kind}.yaml")
        for name, (content, _) in {**COMMON_FILES, **specific}.items():
            p = d / f"{kind}_{name}.yaml"
            files[f"{kind}_{name}"] = str(p)
            if name == "dir":
                p.mkdir()
            elif content is not None:
                p.write_bytes(content if isinstance(content, bytes) else content.encode())
    cv2.imwrite(str(d / "blank.png"), np.full((720, 960, 3), 200, np.uint8))
    files["image"] = str(d / "blank.png")
    (d / "garbage.mp4").write_bytes(bytes(range(256)) * 64)
    (d / "garbage.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    (d / "garbage.csv").write_bytes(b"\xff\xfe\x00\x01garbage")
    (d / "empty.csv").write_bytes(b"")
    (d / "nan.csv").write_text("stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3\n0.1,1,nan,2,3,4,5,6,7,8\n")
    (d / "short.csv").write_text("stamp,tag_id,x0,y0,x1,y1,x2,y2,x3,y3\n0.1,1,1,2,3\n")
    (d / "notes.txt").write_text("hello\n")
    (d / "garbage.mcap").write_bytes(b"garbage\x00\xff" * 100)
    (d / "empty.mcap").write_bytes(b"")
    (d / "emptydir").mkdir()
    return files


@dataclass(frozen=True)
class Outcome:
    returncode: int | None  # None: it hung (killed after TIMEOUT_S)
    stdout: str
    stderr: str
    seconds: float


def _run(args: list[str], timeout_s: float = TIMEOUT_S) -> Outcome:
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tellonav.cli", *args],
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        errors="replace",
        start_new_session=True,  # so a hang is ended with whatever it started, and nothing else
    )
    try:
        out, err = proc.communicate(timeout=timeout_s)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        code = None
    return Outcome(code, out, err, time.monotonic() - t0)


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, tuple[list[str], Outcome]], dict[str, str]]:
    files = _write_files(tmp_path_factory.mktemp("hostile"))
    argv = {name: [_fill(a, files) for a in row.args] for name, row in ROWS.items()}
    t0 = time.monotonic()
    with ThreadPoolExecutor(max_workers=2) as pool:
        done = dict(zip(argv, pool.map(_run, argv.values()), strict=True))
    slowest = max(done, key=lambda name: done[name].seconds)
    print(f"\n{len(done)} rows in {time.monotonic() - t0:.1f} s (slowest {slowest}: {done[slowest].seconds:.1f} s)")
    return {name: (argv[name], done[name]) for name in argv}, files


@pytest.mark.process
@pytest.mark.parametrize("name", list(ROWS))
def test_bad_input_gives_one_clear_line(outcomes, name: str) -> None:
    results, files = outcomes
    argv, o = results[name]
    shown = "tellonav " + shlex.join(argv)
    assert o.returncode is not None, f"{shown}: no answer within {TIMEOUT_S} s (a hang)"
    assert "Traceback" not in o.stderr + o.stdout, f"{shown}:\n{o.stderr}"
    lines = o.stderr.strip().splitlines()
    assert len(lines) == 1, f"{shown}: expected one line on stderr, got:\n{o.stderr}"
    assert o.returncode != 0, f"{shown}: exit 0 with {lines[0]!r}"
    assert lines[0].startswith("tellonav"), lines[0]
    assert _fill(ROWS[name].expect, files) in lines[0], f"{shown}: {lines[0]}"


def test_the_table_covers_every_command_and_every_class_of_file() -> None:
    commands = {next((a for a in row.args if not a.startswith("-")), "") for row in ROWS.values()}
    assert {"sim", "status", "record", "log", "slam", "map", "control", "fly", "router", "demo"} <= commands
    assert {"sim record", "map build", "map export"} <= {" ".join(row.args[:2]) for row in ROWS.values()}
    for kind in SPECIFIC_FILES:
        assert {f"{kind}-{name}" for name in COMMON_FILES} <= set(ROWS), kind
        assert {"truncated", "dupkey", "wrongtype"} <= set(SPECIFIC_FILES[kind]), kind


def test_each_command_is_registered_by_the_modules_the_cli_imports_for_it() -> None:
    """``tellonav X`` imports only COMMAND_MODULES[X]: those modules must register X (and all of them,
    every command)."""
    import importlib

    from tellonav import cli

    registered: dict[str, set[str]] = {}
    for module in cli.SUBCOMMAND_MODULES:
        parser = argparse.ArgumentParser()
        importlib.import_module(module).register(parser.add_subparsers())
        for action in parser._subparsers._group_actions:  # type: ignore[union-attr]
            for command in action.choices:
                registered.setdefault(command, set()).add(module)
    assert set(registered) == set(cli.COMMAND_MODULES)
    for command, modules in registered.items():
        assert modules <= set(cli.COMMAND_MODULES[command]), command
    assert "record" in cli.build_parser(["sim"])._subparsers._group_actions[0].choices["sim"].format_help()  # type: ignore[union-attr]


def _short_log(path: Path, frames: int, spacing_ns: int = 33_333_333) -> None:
    """A flight log of ``frames`` rendered frames past the wall course (as a live recorder writes it),
    ``spacing_ns`` apart."""
    import math

    from tellonav.camera import load_camera
    from tellonav.course import load_course
    from tellonav.geometry import Transform
    from tellonav.log.writer import FlightLogWriter
    from tellonav.messages import AccessUnit
    from tellonav.sim.encode import H264Encoder, is_keyframe
    from tellonav.sim.render import Renderer, RenderOptions

    course = load_course(REPO / "config/courses/walls.yaml")
    camera = load_camera(REPO / "config/cameras/tello.yaml")
    renderer = Renderer(course, camera, RenderOptions(noise_sigma=0.0, background_scale=4, supersample=1))
    encoder = H264Encoder(camera.width, camera.height, fps=30, keyframe_interval=10)
    with FlightLogWriter.open(path) as log:
        for i in range(frames):
            world_T_body = Transform.from_rpy(0, 0, math.pi / 2, [0.0, -2.2 + 0.01 * i, -0.1])
            image = renderer.render(world_T_body * camera.body_T_cam, np.random.default_rng(i))
            for unit in encoder.encode(image):
                log.on_access_unit(AccessUnit(1_000_000_000 + i * spacing_ns, unit, is_keyframe(unit)))


@pytest.mark.process
@pytest.mark.slow
def test_a_replay_given_duration_1e9_ends_with_its_log(tmp_path: Path) -> None:
    log = tmp_path / "short.mcap"
    _short_log(log, 12)
    args = ["slam", "--replay", str(log), "--duration", "1e9", "--origin-mount", "wall", "--no-log"]
    o = _run([*args, "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"], timeout_s=90.0)
    assert o.returncode == 0, o.stderr
    assert "Traceback" not in o.stderr
    assert "tellonav slam: 12 frames" in o.stderr


@pytest.mark.process
@pytest.mark.slow
def test_a_realtime_replay_longer_than_its_duration_stops_after_the_duration(tmp_path: Path) -> None:
    log = tmp_path / "slow.mcap"
    _short_log(log, 12, spacing_ns=1_000_000_000)  # 11 s of log in real time
    args = ["slam", "--replay", str(log), "--realtime", "--duration", "2", "--origin-mount", "wall", "--no-log"]
    o = _run([*args, "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"], timeout_s=90.0)
    assert o.returncode == 0, o.stderr
    frames = int(re.search(r"tellonav slam: (\d+) frames", o.stderr)[1])  # type: ignore[index]
    assert 1 <= frames < 12, o.stderr
