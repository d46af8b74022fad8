"""Seeded scenes and Tello-like flights for the robustness matrix (issue 11). Pure: no I/O, no clock.

A ``Flight`` is a scene (room + markers), a path (the body's pose at any time), the camera's mount and
lens, and the Tello-like state the estimator gets at 10 Hz (attitude in whole degrees, body velocity in
whole dm/s, as the real drone's SDK rounds them). Kinds:

* ``floor_loop``: 16 floor markers round a rectangle in a 3 x 4 m room, flown round once along the line;
* ``corridor``: up to 30 floor markers in a line (spacing 0.5-1.0 m: one or two markers in view at the
  widest), flown once to the end;
* ``walls``: 12 markers on the walls of a 3 x 4 m room, the camera turned to the wall from 1.2-1.35 m;
* ``mixed``: a floor loop of markers 6-15 cm across, AprilTag 36h11.

Every seed draws the layout, the marker ids' rotations, the speed (0.15-0.8 m/s), the height (0.3-1 m),
the camera's tilt (8-13 degrees down) and the start of the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robust.render import Lens, Marker, Room, Scene, make_scene

KINDS = ("floor_loop", "corridor", "walls", "mixed")
STATE_PERIOD_NS = 100_000_000
FPS = 30.0


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


# optical axes in a level body (x forward, y left, z up): cam x = -body y, cam y = -body z, cam z = body x
_BODY_R_CAM_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def body_T_cam(tilt_down_deg: float) -> np.ndarray:
    return _pose(_ry(math.radians(tilt_down_deg)) @ _BODY_R_CAM_LEVEL, np.array([0.04, 0.0, 0.0]))


@dataclass(frozen=True, eq=False)
class Path:
    """A closed or open polyline (N, 2) in the floor plane flown at ``speed`` with its corners rounded,
    at ``height`` (+- a slow wobble); the body's yaw is the heading plus ``yaw_offset``."""

    points: np.ndarray
    speed: float
    height: float
    yaw_offset: float
    closed: bool
    wobble_phase: float

    def _resampled(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.vstack([self.points, self.points[:1]]) if self.closed else self.points
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        fine = np.arange(0.0, s[-1], 0.01)
        xy = np.column_stack([np.interp(fine, s, pts[:, 0]), np.interp(fine, s, pts[:, 1])])
        # round the corners: a moving average over 0.6 m of path
        k = 61
        pad = (
            np.vstack([xy[-k:], xy, xy[:k]])
            if self.closed
            else np.vstack([xy[:1].repeat(k, 0), xy, xy[-1:].repeat(k, 0)])
        )
        ker = np.ones(k) / k
        sm = np.column_stack([np.convolve(pad[:, i], ker, mode="same") for i in (0, 1)])[k:-k]
        return fine, sm

    def length(self) -> float:
        return float(self._resampled()[0][-1])


@dataclass(frozen=True, eq=False)
class Flight:
    kind: str
    seed: int
    scene: Scene
    path: Path
    tilt_down_deg: float
    origin_mount: str
    dictionary: str
    duration_s: float

    def body_poses(self, stamps_s: np.ndarray) -> list[np.ndarray]:
        """``world_T_body`` (4x4) at the stamps: along the path, yaw the heading, pitch and roll from the
        acceleration (a multirotor tilts to accelerate) plus a small wobble."""
        fine, xy = self.path._resampled()
        total = fine[-1]
        s = np.clip(stamps_s * self.path.speed, 0.0, total - 0.02)
        out = []
        for si, ti in zip(s, stamps_s, strict=True):
            p = np.array([np.interp(si, fine, xy[:, 0]), np.interp(si, fine, xy[:, 1])])
            ahead = np.array([np.interp(si + 0.05, fine, xy[:, 0]), np.interp(si + 0.05, fine, xy[:, 1])])
            back = np.array([np.interp(si - 0.05, fine, xy[:, 0]), np.interp(si - 0.05, fine, xy[:, 1])])
            d = ahead - back
            heading = math.atan2(d[1], d[0])
            curv = (ahead + back - 2 * p) / 0.05**2  # lateral acceleration / speed^2
            a_lat = float(np.cross(d / max(np.linalg.norm(d), 1e-9), curv)) * self.path.speed**2
            w = self.path.wobble_phase
            roll = -math.atan2(a_lat, 9.81) + math.radians(0.8) * math.sin(1.3 * ti + w)
            pitch = math.radians(0.8) * math.sin(0.9 * ti + 2 * w)
            z = self.path.height + 0.04 * math.sin(0.5 * ti + w)
            R = _rz(heading + self.path.yaw_offset) @ _ry(pitch) @ _rx(roll)
            out.append(_pose(R, np.array([p[0], p[1], z])))
        return out


def _floor_marker(mid: int, size: float, x: float, y: float, yaw: float, dictionary: str) -> Marker:
    return Marker(mid, size, _pose(_rz(yaw), np.array([x, y, 0.0])), dictionary)


def _rect(w: float, h: float, x0: float, y0: float) -> np.ndarray:
    return np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])


def _along(poly: np.ndarray, n: int, closed: bool, start_m: float = 0.0) -> np.ndarray:
    pts = np.vstack([poly, poly[:1]]) if closed else poly
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.linspace(0.0, s[-1], n, endpoint=not closed)
    at = (at + start_m) % s[-1] if closed else at
    return np.column_stack([np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])])


def make_flight(kind: str, seed: int, max_duration_s: float = 30.0) -> Flight:
    """The seeded flight of ``kind`` (see the module)."""
    rng = np.random.default_rng([11, KINDS.index(kind), seed])
    tilt = float(rng.uniform(8.0, 13.0))
    height = float(rng.uniform(0.3, 1.0))
    dictionary = "DICT_7X7_100"
    mount = "floor"
    yaw_offset = 0.0
    first_view = height / math.tan(math.radians(tilt + 12.0))  # floor ahead in the middle of the view
    if kind in ("floor_loop", "mixed"):
        room = Room(0.0, 3.0, 0.0, 4.0, seed=seed)
        w, h = rng.uniform(1.8, 2.2), rng.uniform(2.6, 3.0)
        poly = _rect(w, h, (3.0 - w) / 2, (4.0 - h) / 2)
        # fly the loop once from a seeded corner, with marker 1 in the middle of the first view, and on
        # to marker 1 again
        start = int(rng.integers(0, 4))
        path_pts = np.roll(poly, -start, axis=0)
        at = _along(path_pts, 16, closed=True, start_m=first_view)
        if kind == "mixed":
            dictionary = "DICT_APRILTAG_36h11"
            sizes = rng.choice([0.06, 0.08, 0.10, 0.15], 16)
        else:
            sizes = np.full(16, 0.10)
        ids = [1, *rng.choice(np.arange(2, 80), 15, replace=False).tolist()]
        jitter = np.vstack([[0.0, 0.0], rng.normal(0, 0.05, (15, 2))])
        markers = [
            _floor_marker(
                int(i),
                float(sz),
                float(p[0] + j[0]),
                float(p[1] + j[1]),
                float(rng.uniform(-math.pi, math.pi)),
                dictionary,
            )
            for i, sz, p, j in zip(ids, sizes, at, jitter, strict=True)
        ]
        again = path_pts[0] + (path_pts[1] - path_pts[0]) / np.linalg.norm(path_pts[1] - path_pts[0]) * 0.6
        path_pts = np.vstack([path_pts, path_pts[:1], again])
        closed = False
        speed = float(rng.uniform(0.3, 0.8))
    elif kind == "corridor":
        n = int(rng.integers(16, 31))
        spacing = float(rng.uniform(0.5, 1.0))
        length = (n - 1) * spacing
        room = Room(-first_view - 0.7, length + 1.5, -1.2, 1.2, seed=seed)
        xs = np.arange(n) * spacing
        ids = [1, *rng.choice(np.arange(2, 80), n - 1, replace=False).tolist()]
        markers = [
            _floor_marker(
                int(i), 0.10, float(x), float(rng.normal(0, 0.08)), float(rng.uniform(-math.pi, math.pi)), dictionary
            )
            for i, x in zip(ids, xs, strict=True)
        ]
        path_pts = np.array([[-first_view, 0.0], [length - 0.3, 0.0]])
        closed = False
        speed = float(rng.uniform(0.3, 0.8))
    elif kind == "walls":
        mount = "wall"
        height = float(rng.uniform(0.6, 1.0))
        room = Room(0.0, 3.0, 0.0, 4.0, seed=seed)
        markers = []
        ids = [1, *rng.choice(np.arange(2, 80), 11, replace=False).tolist()]
        slots = []  # (wall, along) : 2 on each 3 m wall, 4 on each 4 m wall
        for wall, n_on, span in (("y0", 2, 3.0), ("x1", 4, 4.0), ("y1", 2, 3.0), ("x0", 4, 4.0)):
            for a in 0.6 + np.arange(n_on) * (span - 1.2) / (n_on - 1):  # 0.6 m from the corners, even
                slots.append((wall, float(a + rng.normal(0, 0.05))))
        # flown 1.2-1.35 m from the walls: a 10 cm marker is 65-75 px, the view +-0.65 m of wall, and some
        # marker is always in it (nearer, the 1.8 m between the 3 m walls' two leave the view empty)
        d = float(rng.uniform(1.2, 1.35))
        slots[0] = ("y0", d)  # marker 1 straight ahead of the start
        for mid, (wall, a) in zip(ids, slots, strict=True):
            z = height - 0.25 + float(rng.uniform(-0.25, 0.25))  # in view of a camera 10 deg down at 1.4 m
            # marker z points into the room, y up, x = y cross z
            normal, t = {
                "y0": ((0.0, 1.0, 0.0), (a, 0.0, z)),
                "x1": ((-1.0, 0.0, 0.0), (3.0, a, z)),
                "y1": ((0.0, -1.0, 0.0), (3.0 - a, 4.0, z)),
                "x0": ((1.0, 0.0, 0.0), (0.0, 4.0 - a, z)),
            }[wall]
            up = np.array([0.0, 0.0, 1.0])
            R = np.column_stack([np.cross(up, normal), up, normal])
            markers.append(Marker(int(mid), 0.10, _pose(R, np.array(t, float)), dictionary))
        poly = _rect(3.0 - 2 * d, 4.0 - 2 * d, d, d)
        path_pts = np.vstack([poly, poly[:1]])
        closed = False
        yaw_offset = -math.pi / 2  # counter-clockwise round the room, looking right: at the wall
        speed = float(rng.uniform(0.15, 0.5))
    else:
        raise ValueError(kind)
    path = Path(path_pts, speed, height, yaw_offset, closed, float(rng.uniform(0, 2 * math.pi)))
    duration = min(max_duration_s, path.length() / speed)
    return Flight(kind, seed, make_scene(room, markers), path, tilt, mount, dictionary, duration)


# --- cameras ----------------------------------------------------------------------------------------


def lens_variant(name: str) -> Lens:
    """960 x 720 lenses: ``mild`` (Tello-like focal length, small distortion, centred), ``strong`` (barrel
    with a k3 term, tangential, principal point 25/18 px off centre) and ``wide`` (shorter focal length,
    strong distortion, off centre)."""
    if name == "mild":
        return Lens(960, 720, 920.0, 920.0, 482.0, 356.0, (-0.02, 0.05, 0.0, 0.0, 0.0))
    if name == "strong":
        return Lens(960, 720, 905.0, 912.0, 505.0, 342.0, (-0.30, 0.14, 0.0012, -0.0009, -0.035))
    if name == "wide":
        return Lens(960, 720, 700.0, 703.0, 466.0, 377.0, (-0.28, 0.09, -0.001, 0.0011, -0.014))
    raise ValueError(name)


@dataclass(frozen=True)
class TelloLikeState:
    """What the estimator gets at 10 Hz, rounded as the Tello's SDK rounds it."""

    stamp_ns: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    velocity_body_mps: tuple[float, float, float]
    tof_m: float  # the ToF range to the floor (z = 0) along the body's down axis, whole cm


def states(flight: Flight, rng: np.random.Generator) -> list[TelloLikeState]:
    """The state at 10 Hz: attitude (+ 0.2 deg noise) in whole degrees, body velocity (+ 2 cm/s noise) in
    whole dm/s, by a centred difference of the path; the ToF range (+ 1 cm noise, from a generator of its
    own so that the other readings keep their draws) in whole cm."""
    tof_rng = np.random.default_rng([flight.seed, 11])
    out = []
    n = int(flight.duration_s * 1e9 // STATE_PERIOD_NS) + 1
    for k in range(n):
        t = k * STATE_PERIOD_NS * 1e-9
        T0, T, T1 = flight.body_poses(np.array([t - 0.02, t, t + 0.02]))
        v_world = (T1[:3, 3] - T0[:3, 3]) / 0.04
        v_body = T[:3, :3].T @ v_world + rng.normal(0, 0.02, 3)
        R = T[:3, :3]
        roll = math.atan2(R[2, 1], R[2, 2])
        pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
        yaw = math.atan2(R[1, 0], R[0, 0])
        deg = [round(math.degrees(a) + rng.normal(0, 0.2)) for a in (roll, pitch, yaw)]
        vel = tuple(round(10.0 * v) / 10.0 for v in v_body)
        r, p, y = (math.radians(d) for d in deg)
        cos_tilt = R[2, 2]  # body up against world up: the range along the body's down axis is z / cos
        tof = T[2, 3] / max(cos_tilt, 1e-3) if cos_tilt > 0 else 0.0
        tof_m = round(100.0 * tof + tof_rng.normal(0, 1.0)) / 100.0
        out.append(TelloLikeState(k * STATE_PERIOD_NS, r, p, y, (vel[0], vel[1], vel[2]), tof_m))
    return out
