"""The shipped courses render as the Tello would see them: right markers, right places, right way round."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from conftest import REPO

from tellonav.camera import CameraModel, load_camera
from tellonav.course import load_course
from tellonav.geometry import Transform
from tellonav.markers import marker_corners
from tellonav.sim.render import Renderer, RenderOptions


@pytest.fixture(scope="module")
def camera():
    return load_camera(REPO / "config" / "cameras" / "tello.yaml")


def detect(img: np.ndarray) -> dict[int, np.ndarray]:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_7X7_100), params)
    corners, ids, _ = det.detectMarkers(img)
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2) for i, c in zip(np.ravel(ids), corners, strict=True)}


@pytest.mark.parametrize(
    "course_file,position_m,yaw_deg,expect",
    [
        # rect13 from 1 m up, 1 m behind marker 1, looking along +y (camera tilted 10.5 deg down).
        ("rect13.yaml", (0.0, -1.0, 1.0), 90.0, {3, 4}),
        # walls: 1 m above the floor in the middle of the room, facing the wall of markers 1..5 (+y).
        ("walls.yaml", (0.0, -2.0, 0.0), 90.0, {1, 2, 3}),
        # walls: turned to the +x wall (markers 6..8).
        ("walls.yaml", (0.0, -1.6, 0.0), 0.0, {6, 7, 8}),
    ],
)
def test_course_markers_detected_where_they_are(camera, course_file, position_m, yaw_deg, expect):
    course = load_course(REPO / "config" / "courses" / course_file)
    r = Renderer(course, camera, RenderOptions(noise_sigma=2.0))
    world_T_body = Transform.from_rpy(0.0, 0.0, math.radians(yaw_deg), np.array(position_m))
    world_T_cam = world_T_body * camera.body_T_cam
    img = r.render(world_T_cam, np.random.default_rng(0))
    found = detect(img)
    assert expect <= set(found), sorted(found)
    cam_T_world = world_T_cam.inverse()
    for marker_id, got in found.items():
        m = course.marker(marker_id)  # a decoded id that is not in the course would raise
        true = camera.project((cam_T_world * m.world_T_marker).apply(marker_corners(m.size_m)))
        err = np.linalg.norm(got - true, axis=1)
        # The right marker at the right place, corners in OpenCV's order (not mirrored or rotated).
        assert err.max() < 1.5, (marker_id, err)


def test_camera_leaving_the_room_still_renders(camera):
    course = load_course(REPO / "config" / "courses" / "walls.yaml")
    r = Renderer(course, camera, RenderOptions(noise_sigma=0.0))
    outside = Transform.from_rpy(0.0, 0.0, math.radians(90.0), np.array([0.0, 0.3, 0.0])) * camera.body_T_cam
    img = r.render(outside)
    assert img.shape == (720, 960, 3) and np.isfinite(img).all()


def test_room_edges_are_antialiased(camera):
    """Where walls meet the floor the half-resolution room would leave a staircase; the seam pass brings
    those pixels close to a 4x4-supersampled full-resolution reference."""
    small = CameraModel(camera.fx / 3, camera.fy / 3, camera.cx / 3, camera.cy / 3, camera.dist, 320, 240)
    course = load_course(REPO / "config" / "courses" / "walls.yaml")
    opts = RenderOptions(noise_sigma=0.0, room_texture_budget=400_000)
    default = Renderer(course, small, opts)
    plain = default.with_options(RenderOptions(noise_sigma=0.0, room_texture_budget=400_000, antialias_seams=False))
    reference = Renderer(course, small, RenderOptions(noise_sigma=0.0, room_texture_budget=400_000,
                                                      background_scale=1, supersample=4))
    # Facing the corner of the room, a little down: two wall/floor edges and a wall/wall edge in view.
    pose = Transform.from_rpy(0.0, 0.25, math.radians(45.0), np.array([1.0, -1.0, -0.3])) * camera.body_T_cam
    a, p, ref = (r.render(pose).astype(float) for r in (default, plain, reference))
    seam = np.abs(a - p).max(axis=2) > 8  # the pixels the seam pass changed
    assert seam.sum() > 200
    err_default = np.abs(a - ref)[seam].mean()
    err_plain = np.abs(p - ref)[seam].mean()
    assert err_default < 0.5 * err_plain, (err_default, err_plain)
