"""The simulated camera is geometrically exact: rays, marker edges and corners against cv2.projectPoints."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from conftest import REPO

from tellonav.camera import CameraModel, load_camera
from tellonav.course import Course, CourseMarker, Room
from tellonav.errors import ConfigError
from tellonav.geometry import Transform, rot_x, rot_y, rot_z
from tellonav.markers import marker_corners, marker_image
from tellonav.sim.render import Renderer, RenderOptions, pixel_rays

MARKER_ID = 7
SIZE_M = 0.0957
# Marker 7 lies at the world origin, face up (+z); the room is a small box around it.
ROOM = Room((-3.0, -3.0, -0.5), (3.0, 3.0, 3.0))
FACING = rot_x(math.pi)  # cam_R_marker of a marker seen face-on, upright (its y up = image up)


def one_marker_course(size_m: float = SIZE_M) -> Course:
    return Course(
        "one marker", "DICT_7X7_100", size_m, MARKER_ID, ROOM, Transform.identity(),
        (CourseMarker(MARKER_ID, "forward", Transform.identity(), size_m),),
    )


def world_T_cam_for(cam_T_marker: Transform) -> Transform:
    # The marker frame is the world frame here.
    return cam_T_marker.inverse()


@pytest.fixture(scope="module")
def camera():
    return load_camera(REPO / "config" / "cameras" / "tello.yaml")


@pytest.fixture(scope="module")
def renderer(camera) -> Renderer:
    return Renderer(one_marker_course(), camera, RenderOptions(noise_sigma=0.0, room_texture_budget=300_000))


@pytest.fixture(scope="module")
def big_renderer(camera) -> Renderer:
    return Renderer(one_marker_course(1.0), camera, RenderOptions(noise_sigma=0.0, room_texture_budget=300_000))


def detector() -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_7X7_100), params)


def test_pixel_rays_reproject_onto_their_pixels(camera):
    rng = np.random.default_rng(3)
    us = np.r_[-0.5, 0.0, rng.uniform(0, camera.width - 1, 40), camera.width - 0.5]
    vs = np.r_[-0.5, 0.0, rng.uniform(0, camera.height - 1, 30), camera.height - 0.5]
    x, y = pixel_rays(camera, us, vs)
    pts = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)
    px = camera.project(pts).reshape(x.shape + (2,))
    U, V = np.meshgrid(us, vs)
    err = np.hypot(px[..., 0] - U, px[..., 1] - V)
    assert err.max() < 1e-3  # image corners included, where distortion is largest


def test_output_is_bgr_at_camera_size(renderer, camera):
    img = renderer.render(world_T_cam_for(Transform(FACING, [0.0, 0.0, 1.0])))
    assert img.shape == (camera.height, camera.width, 3) and img.dtype == np.uint8
    assert img.std() > 5  # textured, not a flat fill


def _edge_crossings(img: np.ndarray, rows: np.ndarray, col_lo: np.ndarray, col_hi: np.ndarray,
                    paper: float, ink: float) -> np.ndarray:
    """Edge position along each row, white on the left: left border + the summed white coverage.

    For an area-correct (anti-aliased) image of a straight edge this is exact whatever the filter.
    """
    gray = img.astype(np.float64).mean(axis=2)
    out = []
    for r, a, b in zip(rows, col_lo, col_hi, strict=True):
        w = np.clip((gray[r, a : b + 1] - ink) / (paper - ink), 0.0, 1.0)
        out.append(a - 0.5 + w.sum())
    return np.array(out)


@pytest.mark.parametrize("yaw_deg,tilt_deg,shift_m", [(4.0, 0.0, 0.0), (-9.0, 25.0, 0.08), (13.0, -30.0, -0.05)])
def test_marker_edge_lands_on_true_projection(big_renderer, camera, yaw_deg, tilt_deg, shift_m):
    """The left edge of a 1 m marker (white quiet zone | black border), placed near the image's left side
    where distortion is strongest, falls within 0.1 px of cv2.projectPoints of the true line."""
    half = 0.5
    R = FACING @ rot_y(math.radians(tilt_deg)) @ rot_z(math.radians(yaw_deg))
    # The marker's left edge (x = -0.5) about 1/6 of the image from the left, about 0.9 m away.
    cam_T_marker = Transform(R, [0.21 + shift_m, 0.05, 0.9])
    img = big_renderer.render(world_T_cam_for(cam_T_marker))
    # The true edge, densely projected with OpenCV.
    ys = np.linspace(-half + 0.15, half - 0.15, 2000)
    edge_px = camera.project(cam_T_marker.apply(np.stack([np.full_like(ys, -half), ys, 0 * ys], axis=1)))
    order = np.argsort(edge_px[:, 1])
    ev, eu = edge_px[order, 1], edge_px[order, 0]
    rows = np.arange(math.ceil(ev.min()), math.floor(ev.max()) + 1)
    rows = rows[(rows >= 0) & (rows < camera.height)]
    true_u = np.interp(rows, ev, eu)
    assert 40 < true_u.mean() < 400 and rows.size > 300
    a = np.floor(true_u).astype(int) - 12
    b = np.floor(true_u).astype(int) + 12
    gray = img.astype(np.float64).mean(axis=2)
    paper = float(np.median([gray[r, x - 30 : x - 22].mean() for r, x in zip(rows, a + 12, strict=True)]))
    ink = float(np.median([gray[r, x + 22 : x + 30].mean() for r, x in zip(rows, a + 12, strict=True)]))
    assert paper - ink > 150
    got = _edge_crossings(img, rows, a, b, paper, ink)
    err = got - true_u
    assert abs(err.mean()) < 0.03, err.mean()
    assert np.abs(err).max() < 0.1, np.abs(err).max()


@pytest.mark.parametrize("dist_m,tilt_deg,side_px", [(0.8, 0.0, 110), (0.8, 40.0, 100), (2.0, 0.0, 44)])
def test_detected_corners_match_projection(renderer, camera, dist_m, tilt_deg, side_px):
    """ArUco SUBPIX corners on the render agree with projectPoints; the residual is the detector's known
    inward bias (ECOSYSTEM-NOTES: about 0.17 px at 110 px, 0.35 px at 44 px), not more."""
    det = detector()
    errs, inward = [], []
    for k in range(4):
        rng = np.random.default_rng(k)
        R = FACING @ rot_x(math.radians(tilt_deg)) @ rot_z(math.radians(rng.uniform(-20.0, 20.0)))
        t = np.array([rng.uniform(-0.2, 0.2) * dist_m, rng.uniform(-0.15, 0.15) * dist_m, dist_m])
        cam_T_marker = Transform(R, t)
        img = renderer.render(world_T_cam_for(cam_T_marker))
        corners, ids, _ = det.detectMarkers(img)
        assert ids is not None and list(np.ravel(ids)) == [MARKER_ID]
        got = corners[0].reshape(4, 2)
        true = camera.project(cam_T_marker.apply(marker_corners(SIZE_M)))
        assert abs(np.linalg.norm(true[1] - true[0]) - side_px) < 0.15 * side_px
        e = got - true
        # Same corner order as OpenCV's: not mirrored, not rotated.
        assert np.linalg.norm(e, axis=1).max() < 2.0
        errs.append(np.linalg.norm(e, axis=1).mean())
        centre = true.mean(axis=0)
        radial = (true - centre) / np.linalg.norm(true - centre, axis=1)[:, None]
        inward.append(float(np.mean(np.sum(-e * radial, axis=1))))
    err_bound, inward_bound = (0.3, 0.3) if side_px > 60 else (0.6, 0.45)
    assert np.mean(errs) < err_bound
    assert -0.05 < np.mean(inward) < inward_bound


def test_marker_seen_from_behind_is_not_drawn(renderer):
    # Camera below the marker (it faces +z), looking up at its back.
    cam_T_marker = Transform(np.eye(3), [0.0, 0.0, 0.6])
    img = renderer.render(world_T_cam_for(cam_T_marker))
    _, ids, _ = detector().detectMarkers(img)
    assert ids is None or len(ids) == 0
    centre = img[300:400, 420:520].astype(int).mean(axis=2)
    assert centre.min() > 60  # no ink anywhere in the middle of the image
    front = renderer.render(world_T_cam_for(Transform(FACING, [0.0, 0.0, 0.6])))
    assert front[300:400, 420:520].min() < 60


def test_minified_marker_keeps_its_ink_without_aliasing(camera):
    """Markers whose cells are under a pixel: the rendered ink (area x contrast) matches the printed
    markers' black area, and does not flicker as the camera moves by fractions of a pixel (no aliasing).

    Two renders from the same pose of marker 7 (57 black cells) and marker 14 (49 black cells), which
    share border and quiet zone: their difference is exactly the 8 cells' ink, the background cancels.
    """
    high_room = Room((-3.0, -3.0, -0.5), (3.0, 3.0, 16.0))

    def renderer_of(marker_id: int) -> Renderer:
        course = Course("one", "DICT_7X7_100", SIZE_M, marker_id, high_room, Transform.identity(),
                        (CourseMarker(marker_id, "forward", Transform.identity(), SIZE_M),))
        return Renderer(course, camera, RenderOptions(noise_sigma=0.0, room_texture_budget=300_000))

    r7, r14 = renderer_of(7), renderer_of(14)
    cells = [float((marker_image("DICT_7X7_100", i, 110, 1.0)[5::10, 5::10] < 128).sum()) for i in (7, 14)]
    assert cells == [57.0, 49.0]
    # Ink and paper grey levels, read off a close-up.
    close = r7.render(world_T_cam_for(Transform(FACING, [0.0, 0.0, 0.25]))).astype(float).mean(axis=2)
    paper, ink = np.percentile(close, 95), np.percentile(close, 5)
    dist_m = 15.0
    cell_m = SIZE_M / 9.0
    cell_area_px = camera.fx * camera.fy * cell_m**2 / dist_m**2
    assert cell_area_px < 0.5  # cells well under a pixel: the finest texture would alias badly
    expected = (cells[0] - cells[1]) * cell_area_px * (paper - ink)
    totals = []
    for k in range(8):
        shift = np.array([k * 0.13, k * 0.07, 0.0]) * dist_m / camera.fx  # sub-pixel steps
        pose = world_T_cam_for(Transform(FACING, np.array([0.02, 0.01, dist_m]) + shift))
        a = r7.render(pose).astype(np.float64)
        b = r14.render(pose).astype(np.float64)
        totals.append((b - a).mean(axis=2).sum())
    totals = np.array(totals)
    ratio = totals / expected
    assert np.abs(ratio - 1.0).max() < 0.06, ratio
    assert ratio.std() < 0.03, ratio


def test_noise_has_the_requested_sigma_and_is_seeded(camera):
    r = Renderer(one_marker_course(), camera, RenderOptions(noise_sigma=4.0, room_texture_budget=300_000))
    pose = world_T_cam_for(Transform(FACING, [0.0, 0.0, 1.0]))
    a = r.render(pose, np.random.default_rng(1)).astype(float)
    b = r.render(pose, np.random.default_rng(2)).astype(float)
    a2 = r.render(pose, np.random.default_rng(1)).astype(float)
    clean = r.render(pose).astype(float)
    assert np.array_equal(a, a2)
    assert np.array_equal(clean, r.render(pose).astype(float))
    sigma = (a - b).std() / math.sqrt(2)
    assert 3.6 < sigma < 4.5
    assert abs((a - clean).mean()) < 0.2


def test_blur_exposure_and_vignetting(camera):
    pose = world_T_cam_for(Transform(FACING, [0.0, 0.0, 0.5]))
    base_opts = dict(noise_sigma=0.0, room_texture_budget=300_000)
    base = Renderer(one_marker_course(), camera, RenderOptions(**base_opts))
    sharp = base.render(pose).astype(float)
    blurred = base.with_options(RenderOptions(blur_sigma_px=2.0, **base_opts)).render(pose)
    streak = base.with_options(RenderOptions(motion_blur_px=9.0, **base_opts)).render(pose)
    dark = base.with_options(RenderOptions(exposure_gain=0.5, **base_opts)).render(pose)
    vign = base.with_options(RenderOptions(vignetting=True, **base_opts)).render(pose)
    # Sharing the precomputed geometry does not change the ideal image.
    assert np.array_equal(base.with_options(RenderOptions(**base_opts)).render(pose), sharp.astype(np.uint8))

    def grad(im: np.ndarray) -> float:
        g = im.astype(float).mean(axis=2)
        return float(np.abs(np.diff(g, axis=1)).max())

    assert grad(blurred) < 0.5 * grad(sharp)
    # A horizontal streak smooths across columns far more than across rows.
    sg = streak.astype(float).mean(axis=2)
    assert np.abs(np.diff(sg, axis=1)).max() < 0.5 * np.abs(np.diff(sg, axis=0)).max()
    assert abs(dark.astype(float).mean() / sharp.mean() - 0.5) < 0.02
    assert vign[:40, :40].mean() < 0.85 * sharp[:40, :40].mean()
    assert abs(vign[340:380, 440:480].astype(float).mean() - sharp[340:380, 440:480].mean()) < 3


def test_bad_options_are_config_errors():
    with pytest.raises(ConfigError):
        RenderOptions(supersample=5)
    with pytest.raises(ConfigError):
        RenderOptions(noise_sigma=-1.0)
    with pytest.raises(ConfigError):
        RenderOptions(max_marker_cell_px=48)


def test_other_camera_odd_size_and_strong_distortion():
    """Any OpenCV camera works: an odd image size (room drawn at full resolution) and a rational model."""
    cam = CameraModel(500.0, 502.0, 320.3, 240.7, (0.12, -0.25, 0.001, -0.002, 0.05, 0.01, 0.0, 0.0), 641, 481)
    r = Renderer(one_marker_course(), cam, RenderOptions(noise_sigma=0.0, room_texture_budget=300_000))
    cam_T_marker = Transform(FACING @ rot_z(math.radians(8.0)), [-0.12, 0.08, 0.5])
    img = r.render(world_T_cam_for(cam_T_marker))
    assert img.shape == (481, 641, 3)
    corners, ids, _ = detector().detectMarkers(img)
    assert ids is not None and list(np.ravel(ids)) == [MARKER_ID]
    true = cam.project(cam_T_marker.apply(marker_corners(SIZE_M)))
    assert np.linalg.norm(corners[0].reshape(4, 2) - true, axis=1).mean() < 0.4
