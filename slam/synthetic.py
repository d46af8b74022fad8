"""Synthetic camera paths and corner projections for tests and benchmarks. Pure (seeded rng passed in).

Frames: ``world`` of the course, body x forward / y left / z up, optical camera; metres, radians.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from tellonav.camera import CameraModel
from tellonav.course import Course
from tellonav.geometry import Transform
from tellonav.markers import marker_corners


def polyline_path(
    waypoints_xy: np.ndarray, height_m: float, step_m: float, turn_step_rad: float = math.radians(3.0)
) -> list[Transform]:
    """``world_T_body`` along straight legs between waypoints at a fixed height, turning in place at each."""
    pts = np.asarray(waypoints_xy, dtype=np.float64)
    poses: list[Transform] = []
    yaw = None
    for a, b in itertools.pairwise(pts):
        d = b - a
        length = float(np.linalg.norm(d))
        if length < 1e-9:
            continue
        leg_yaw = math.atan2(d[1], d[0])
        if yaw is not None:
            dy = (leg_yaw - yaw + math.pi) % (2 * math.pi) - math.pi
            n = max(1, int(abs(dy) / turn_step_rad))
            for k in range(1, n + 1):
                poses.append(Transform.from_rpy(0.0, 0.0, yaw + dy * k / n, [a[0], a[1], height_m]))
        yaw = leg_yaw
        n = max(1, int(length / step_m))
        for k in range(n):
            p = a + d * k / n
            poses.append(Transform.from_rpy(0.0, 0.0, yaw, [p[0], p[1], height_m]))
    return poses


def visible_corners(
    course: Course,
    camera: CameraModel,
    world_T_cam: Transform,
    rng: np.random.Generator | None = None,
    noise_px: float = 0.0,
    margin_px: float = 25.0,
    min_side_px: float = 15.0,
) -> dict[int, np.ndarray]:
    """Distorted pixel corners (4, 2) of every marker fully in view and facing the camera."""
    cam_T_world = world_T_cam.inverse()
    out: dict[int, np.ndarray] = {}
    for m in course.markers:
        wp = m.world_T_marker.apply(marker_corners(m.size_m))
        to_cam = world_T_cam.t - m.world_T_marker.t
        if float(m.world_T_marker.R[:, 2] @ to_cam) <= 0.0:  # seen from behind
            continue
        pc = cam_T_world.apply(wp)
        if np.any(pc[:, 2] < 0.1):
            continue
        px = camera.project(pc)
        if np.any(px[:, 0] < margin_px) or np.any(px[:, 0] > camera.width - margin_px):
            continue
        if np.any(px[:, 1] < margin_px) or np.any(px[:, 1] > camera.height - margin_px):
            continue
        if float(np.min(np.linalg.norm(px - np.roll(px, -1, axis=0), axis=1))) < min_side_px:
            continue
        if rng is not None and noise_px > 0:
            px = px + rng.normal(0.0, noise_px, px.shape)
        out[m.marker_id] = px
    return out


def look_at(position_m: np.ndarray, target_m: np.ndarray) -> Transform:
    """``world_T_cam`` of an optical camera at ``position_m`` looking at ``target_m`` (image top = world up)."""
    p = np.asarray(position_m, dtype=np.float64)
    z = np.asarray(target_m, dtype=np.float64) - p
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return Transform(np.column_stack([x, y, z]), p)


def look_at_path(
    targets_m: np.ndarray, offset_m: np.ndarray | list[float], step_m: float, height_m: float | None = None
) -> list[Transform]:
    """Cameras sweeping along the polyline ``targets_m`` (N, 3), each at ``target + offset`` looking at
    its target; ``height_m`` (if given) overrides the camera's z. Offsets are in world axes."""
    pts = np.asarray(targets_m, dtype=np.float64)
    off = np.asarray(offset_m, dtype=np.float64)
    out = []
    for a, b in itertools.pairwise(pts):
        n = max(1, int(np.linalg.norm(b - a) / step_m))
        for k in range(n):
            t = a + (b - a) * k / n
            p = t + off
            if height_m is not None:
                p = np.array([p[0], p[1], height_m])
            out.append(look_at(p, t))
    return out
