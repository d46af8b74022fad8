"""slam.detect: border rule, ignore list, per-id sizes, IPPE candidates, edge refinement on simulator
renders (bias and RMS against the renders' geometric truth), mirrored markers, and the real ArUco photos."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import REPO, need_testdata

from slam.detect import DetectorConfig, MarkerDetector, detections_from_corners, near_border
from slam.edges import EdgeRefineConfig, refine_corners_by_edges, refine_corners_by_edges_batch
from slam.synthetic import polyline_path, visible_corners
from tellonav.camera import CameraModel, load_camera
from tellonav.course import load_course
from tellonav.errors import ConfigError, InputError
from tellonav.markers import marker_image
from tellonav.sim.render import Renderer, RenderOptions

CAM = load_camera(REPO / "config/cameras/tello.yaml")
DICT = "DICT_7X7_100"


def need(rel: str) -> Path:
    return need_testdata(rel)


def paste(img: np.ndarray, marker_id: int, quad_px: np.ndarray, dictionary: str = DICT) -> np.ndarray:
    """Warp the printed marker (1-cell quiet zone) so its black border's corners land on ``quad_px``."""
    side = 220
    m = marker_image(dictionary, marker_id, side, 1.0)
    cells = 9 if dictionary == DICT else 8
    q = side / (cells + 2)  # quiet zone width in the marker image
    src = np.float32([[q, q], [side - q, q], [side - q, side - q], [q, side - q]]) - 0.5
    H = cv2.getPerspectiveTransform(src, np.float32(quad_px))
    warped = cv2.warpPerspective(m, H, (img.shape[1], img.shape[0]), flags=cv2.INTER_AREA, borderValue=0)
    mask = cv2.warpPerspective(np.full_like(m, 255), H, (img.shape[1], img.shape[0])) > 127
    out = img.copy()
    out[mask] = warped[mask]
    return out


def square(x0: float, y0: float, s: float) -> np.ndarray:
    return np.array([[x0, y0], [x0 + s, y0 + 3], [x0 + s - 2, y0 + s], [x0 - 3, y0 + s - 2]], np.float64)


@pytest.fixture(scope="module")
def board() -> np.ndarray:
    """A 960x720 gray image with markers 1, 2, 3 well inside and marker 4 touching the left border."""
    img = np.full((720, 960), 120, np.uint8)
    img = paste(img, 1, square(150, 150, 120))
    img = paste(img, 2, square(450, 200, 100))
    img = paste(img, 3, square(650, 420, 140))
    img = paste(img, 4, square(8, 450, 110))  # x < 2 % of 960 = 19.2 px
    return img


def test_border_rule_drops_and_lists_markers_near_the_border(board: np.ndarray) -> None:
    fd = MarkerDetector().detect(board, CAM, 5)
    assert sorted(fd.ids) == [1, 2, 3]
    assert fd.rejected_near_border == (4,)
    assert fd.stamp_ns == 5 and fd.image_size == (960, 720)
    # with no border margin the same marker is kept
    fd0 = MarkerDetector(DetectorConfig(border_fraction=0.0)).detect(board, CAM, 5)
    assert sorted(fd0.ids) == [1, 2, 3, 4] and fd0.rejected_near_border == ()
    assert near_border(square(8, 450, 110), (960, 720), 0.02)
    assert not near_border(square(150, 150, 120), (960, 720), 0.02)


def test_ignore_ids_and_per_id_sizes(board: np.ndarray) -> None:
    cfg = DetectorConfig(ignore_ids=frozenset({2}), sizes_m={3: 0.2})
    fd = MarkerDetector(cfg).detect(board, CAM, 0)
    assert sorted(fd.ids) == [1, 3]
    by_id = {d.marker_id: d for d in fd.detections}
    assert by_id[1].size_m == pytest.approx(0.0957) and by_id[3].size_m == pytest.approx(0.2)
    # the same corners with a marker twice the size put it twice as far away
    c = by_id[3].corners_px
    near = detections_from_corners({3: c}, CAM, 0, (960, 720), DetectorConfig(marker_size_m=0.1)).detections[0]
    far = detections_from_corners({3: c}, CAM, 0, (960, 720), DetectorConfig(marker_size_m=0.2)).detections[0]
    ratio = np.linalg.norm(far.candidates[0].cam_T_marker.t) / np.linalg.norm(near.candidates[0].cam_T_marker.t)
    assert ratio == pytest.approx(2.0, rel=1e-6)


def test_both_ippe_candidates_and_gray_equals_bgr(board: np.ndarray) -> None:
    det = MarkerDetector()
    gray = det.detect(board, CAM, 0)
    bgr = det.detect(cv2.cvtColor(board, cv2.COLOR_GRAY2BGR), CAM, 0)
    assert gray.ids == bgr.ids and len(gray.ids) == 3
    for a, b in zip(gray.detections, bgr.detections, strict=True):
        np.testing.assert_allclose(a.corners_px, b.corners_px, atol=1e-9)
        assert len(a.candidates) == 2
        e0, e1 = (c.reprojection_error_px for c in a.candidates)
        assert e0 <= e1
        # the two solutions differ (the planar ambiguity), both in front of the camera
        assert a.candidates[0].cam_T_marker.angle_to(a.candidates[1].cam_T_marker) > 1e-3
        assert all(c.cam_T_marker.t[2] > 0 for c in a.candidates)
        assert not a.corners_px.flags.writeable


def test_bad_input_and_config_raise() -> None:
    with pytest.raises(InputError):
        MarkerDetector().detect(np.zeros((0, 0), np.uint8), CAM, 0)
    with pytest.raises(ConfigError):
        DetectorConfig(corner_refinement="MAGIC")
    with pytest.raises(ConfigError):
        DetectorConfig(threshold_windows_px=(4, 8))
    with pytest.raises(ConfigError):
        DetectorConfig(threshold_windows_px=(5, 9, 15))


def test_mirrored_markers_are_not_detected(board: np.ndarray) -> None:
    det = MarkerDetector(DetectorConfig(border_fraction=0.0))
    assert len(det.detect(board, CAM, 0).ids) == 4
    # a marker seen from behind (through the paper) shows its mirror image: nothing may decode
    assert det.detect(cv2.flip(board, 1), CAM, 0).ids == ()
    assert det.detect(cv2.flip(board, 0), CAM, 0).ids == ()


# --- edge refinement on simulator renders ------------------------------------------------------------


@pytest.fixture(scope="module")
def renders() -> list[tuple[np.ndarray, dict[int, np.ndarray]]]:
    """Thesis course 2 from 0.4 m along its legs (noise 2 grey levels, seeded) with true corners."""
    course = load_course(REPO / "config/courses/rect13.yaml")
    pts = np.array([[m.world_T_marker.t[0], m.world_T_marker.t[1]] for m in course.markers][:8])
    poses = polyline_path(np.vstack([[0.0, -1.0], pts]), 0.4, 0.05)[::6]
    renderer = Renderer(course, CAM, RenderOptions(noise_sigma=2.0))
    rng = np.random.default_rng(7)
    out = []
    for world_T_body in poses:
        world_T_cam = world_T_body * CAM.body_T_cam
        truth = visible_corners(course, CAM, world_T_cam, margin_px=0.0, min_side_px=0.0)
        out.append((renderer.render(world_T_cam, rng), truth))
    return out


def corner_stats(renders, cfg: DetectorConfig) -> tuple[float, float, float, int]:
    """Mean signed radial corner error (px, + outward), RMS corner error (px), median PnP range error."""
    det = MarkerDetector(cfg)
    radial, err, scale = [], [], []
    for img, truth in renders:
        for d in det.detect(img, CAM, 0).detections:
            g = truth[d.marker_id]
            out = (g - g.mean(axis=0)) / np.linalg.norm(g - g.mean(axis=0), axis=1)[:, None]
            radial.extend(np.sum((d.corners_px - g) * out, axis=1))
            err.extend(np.linalg.norm(d.corners_px - g, axis=1))
            true_t = detections_from_corners({d.marker_id: g}, CAM, 0, (960, 720)).detections[0]
            scale.append(
                np.linalg.norm(d.candidates[0].cam_T_marker.t) / np.linalg.norm(true_t.candidates[0].cam_T_marker.t) - 1
            )
    return float(np.mean(radial)), float(np.sqrt(np.mean(np.square(err)))), float(np.median(scale)), len(err) // 4


def test_edge_refinement_removes_the_inward_corner_bias(renders) -> None:
    sub_bias, sub_rms, sub_scale, n_sub = corner_stats(renders, DetectorConfig(edge_refine=False))
    edge_bias, edge_rms, edge_scale, n_edge = corner_stats(renders, DetectorConfig())
    assert n_edge == n_sub >= 20
    # ArUco's SUBPIX corners sit inside the marker (measured ~-0.26 px here): markers look too small
    assert sub_bias < -0.15 and sub_scale > 0.002
    assert abs(edge_bias) < 0.06 and abs(edge_bias) < abs(sub_bias) / 4
    assert edge_rms < 0.6 * sub_rms
    assert abs(edge_scale) < 0.001


def test_refinement_batch_matches_single_markers_and_falls_back(renders) -> None:
    det = MarkerDetector(DetectorConfig(edge_refine=False))
    grays = [cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) for img, _ in renders]
    gray = max(grays, key=lambda g: len(det.detect(g, CAM, 0).detections))
    raw = det.detect(gray, CAM, 0)
    assert len(raw.detections) >= 2
    corners = np.stack([d.corners_px for d in raw.detections])
    batch = refine_corners_by_edges_batch(gray, corners, CAM)
    for c, b in zip(corners, batch, strict=True):
        np.testing.assert_allclose(refine_corners_by_edges(gray, c, CAM), b, atol=1e-6)
        longest = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).max()
        assert 0 < np.max(np.linalg.norm(b - c, axis=1)) <= max(1.5, 0.05 * longest) + 1e-9
    assert refine_corners_by_edges_batch(gray, np.zeros((0, 4, 2)), CAM).shape == (0, 4, 2)
    # a blank image has no edges: every corner keeps ArUco's
    blank = np.full_like(gray, 128)
    np.testing.assert_allclose(refine_corners_by_edges_batch(blank, corners, CAM), corners, atol=1e-6)
    # corners 6 px off the marker: no edge where expected; whatever is found, no corner moves past the limit
    shifted = corners + 6.0
    moved = np.linalg.norm(refine_corners_by_edges_batch(gray, shifted, CAM) - shifted, axis=2)
    limit = np.maximum(1.5, 0.05 * np.linalg.norm(shifted - np.roll(shifted, -1, axis=1), axis=2).max(axis=1))
    assert np.all(moved <= limit[:, None] + 1e-9)
    # with a tight limit, a refinement that wanders is refused and ArUco's corner kept
    tight = refine_corners_by_edges_batch(gray, shifted, CAM, EdgeRefineConfig(max_shift_px=0.2, max_shift_fraction=0))
    moved = np.linalg.norm(tight - shifted, axis=2)
    assert np.all((moved == 0) | (moved <= 0.2 + 1e-9))
    # a marker too small for profiles keeps its corners
    tiny = np.array([[[100.0, 100.0], [108.0, 100.0], [108.0, 108.0], [100.0, 108.0]]])
    np.testing.assert_array_equal(refine_corners_by_edges_batch(gray, tiny, CAM), tiny)
    with pytest.raises(ConfigError):
        EdgeRefineConfig(cells=2)


def test_refinement_recovers_corners_two_px_off(renders) -> None:
    # ArUco's corners on foreshortened floor markers were seen up to 2.9 px off: the re-centred second
    # pass must still find the true edges from corners pulled 2 px toward the centre
    det = MarkerDetector(DetectorConfig(edge_refine=False))
    before, after = [], []
    for img, truth in renders[::3]:
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        for d in det.detect(gray, CAM, 0).detections:
            g = truth[d.marker_id]
            side = np.linalg.norm(g - np.roll(g, -1, axis=0), axis=1)
            if side.min() < 25:
                continue
            inward = g + 2.0 * (g.mean(axis=0) - g) / np.linalg.norm(g.mean(axis=0) - g, axis=1)[:, None]
            r = refine_corners_by_edges_batch(gray, inward[None], CAM)[0]
            before.append(np.linalg.norm(inward - g, axis=1).max())
            after.append(np.linalg.norm(r - g, axis=1).max())
    assert len(after) >= 3
    assert np.median(after) < 0.4 and np.median(before) == pytest.approx(2.0)


# --- the real ArUco tutorial photo ------------------------------------------------------------------


def test_real_photo_finds_every_marker_at_opencvs_gold_corners() -> None:
    img = cv2.imread(str(need("aruco_photos/singlemarkersoriginal.jpg")))
    gold = json.loads(need("aruco_photos/GOLD_CORNERS_from_opencv_test_aruco_tutorial.json").read_text())
    expected = {
        int(k): np.array(v, float).reshape(4, 2) for k, v in gold["singlemarkersoriginal.jpg"]["markers"].items()
    }
    h, w = img.shape[:2]
    # intrinsics unknown: a plausible pinhole camera (corners do not depend on it, only the poses)
    cam = CameraModel(600.0, 600.0, w / 2, h / 2, (0.0, 0.0, 0.0, 0.0, 0.0), w, h)
    for edge in (False, True):
        fd = MarkerDetector(DetectorConfig(dictionary="DICT_6X6_250", edge_refine=edge)).detect(img, cam, 0)
        assert sorted(fd.ids) == [23, 40, 62, 98, 124, 203] == sorted(expected)
        for d in fd.detections:
            # upstream rounds its gold corners to whole pixels and accepts 1 px
            err = np.linalg.norm(d.corners_px - expected[d.marker_id], axis=1)
            assert err.max() < 1.5, (d.marker_id, edge, err)
            assert len(d.candidates) == 2 and math.isfinite(d.candidates[0].reprojection_error_px)
