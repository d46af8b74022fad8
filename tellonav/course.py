"""A course: a world of markers, the room around them, and where the drone starts.

File layout (YAML, ``format: tellonav-course/1``)::

    name: thesis course 1
    dictionary: DICT_7X7_100
    marker_size_m: 0.0957
    origin_id: 1
    room: {min_m: [-1, -2, 0], max_m: [3, 3, 2.5]}   # the textured box the simulator renders
    start: {position_m: [0, -1.2, 0], yaw_deg: 90}   # world_T_body on the ground
    markers:
      - {id: 1, type: forward, position_m: [0, 0, 0], rpy_deg: [0, 0, 0]}

``position_m`` / ``rpy_deg`` (or ``orientation_xyzw``) give ``world_T_marker``; rpy is
``Rz(yaw) Ry(pitch) Rx(roll)``. ``type`` names a row of the marker target table (config/targets).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tellonav.config import Fields, read_yaml
from tellonav.errors import ConfigError
from tellonav.geometry import Transform
from tellonav.markers import check_dictionary, dictionary_size

COURSE_FORMAT = "tellonav-course/1"


@dataclass(frozen=True)
class CourseMarker:
    marker_id: int
    type: str
    world_T_marker: Transform
    size_m: float


@dataclass(frozen=True)
class Room:
    """Axis-aligned box in the world frame; ``min_m[2]`` is the floor height."""

    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    @property
    def floor_z_m(self) -> float:
        return self.min_m[2]


@dataclass(frozen=True)
class Course:
    name: str
    dictionary: str
    marker_size_m: float
    origin_id: int
    room: Room
    world_T_start: Transform  # world_T_body of the drone on the ground before take-off
    markers: tuple[CourseMarker, ...]
    source: str = ""

    def marker(self, marker_id: int) -> CourseMarker:
        for m in self.markers:
            if m.marker_id == marker_id:
                return m
        raise KeyError(marker_id)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.marker_id for m in self.markers)

    def sizes(self) -> dict[int, float]:
        return {m.marker_id: m.size_m for m in self.markers}


def _pose(f: Fields) -> Transform:
    t = np.array(f.floats("position_m", 3))
    if f.has("orientation_xyzw"):
        q = f.floats("orientation_xyzw", 4)
        if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
            f.fail("quaternion must have unit norm", "orientation_xyzw")
        return Transform.from_quat_xyzw(q, t)
    r, p, y = (math.radians(v) for v in f.floats("rpy_deg", 3, [0.0, 0.0, 0.0]))
    return Transform.from_rpy(r, p, y, t)


def load_course(path: str | Path) -> Course:
    src = str(path)
    f = Fields(read_yaml(path), src)
    fmt = f.str("format", COURSE_FORMAT)
    if fmt != COURSE_FORMAT:
        f.fail(f"expected {COURSE_FORMAT!r}, got {fmt!r}", "format")
    dictionary = f.str("dictionary", "DICT_7X7_100")
    try:
        check_dictionary(dictionary)
    except ConfigError as e:
        f.fail(str(e), "dictionary")
    size = f.float("marker_size_m", 0.0957, positive=True)
    origin_id = f.int("origin_id", 1)
    room_f = f.sub("room")
    lo, hi = room_f.floats("min_m", 3), room_f.floats("max_m", 3)
    if not all(a < b for a, b in zip(lo, hi, strict=True)):
        room_f.fail("min_m must be below max_m on every axis")
    start_f = f.sub("start")
    start_t = start_f.floats("position_m", 3)
    yaw = math.radians(start_f.float("yaw_deg", 0.0))
    world_T_start = Transform.from_rpy(0.0, 0.0, yaw, start_t)
    n_ids = dictionary_size(dictionary)
    markers: list[CourseMarker] = []
    seen: set[int] = set()
    for mf in f.items("markers"):
        mid = mf.int("id")
        if not 0 <= mid < n_ids:
            mf.fail(f"id {mid} is not in {dictionary} (0..{n_ids - 1})", "id")
        if mid in seen:
            mf.fail(f"id {mid} appears twice", "id")
        seen.add(mid)
        markers.append(
            CourseMarker(mid, mf.str("type", "forward"), _pose(mf), mf.float("size_m", size, positive=True))
        )
    if not markers:
        f.fail("a course needs at least one marker", "markers")
    return Course(
        f.str("name", Path(src).stem),
        dictionary,
        size,
        origin_id,
        Room((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])),
        world_T_start,
        tuple(markers),
        src,
    )
