"""The robustness benchmark's own renderer (benchmarks/robust/render.py): its geometry. A marker it renders
through a strongly distorted, off-centre lens (k1 k2 p1 p2 k3), supersampled and without gamma or blur,
is detected where its true corners project, within a fraction of a pixel."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from robust.render import Lens, Marker, Room, Sensor, expose, make_scene, ray_map, render_linear, true_corners_px

from slam.detect import DetectorConfig, MarkerDetector
from tellonav.camera import CameraModel

LENS = Lens(640, 480, 520.0, 524.0, 338.0, 226.0, (-0.30, 0.14, 0.0012, -0.0009, -0.035))
LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical axes of a level body


def _camera(pitch_deg: float, height: float) -> np.ndarray:
    a = np.radians(pitch_deg)
    ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    T = np.eye(4)
    T[:3, :3] = ry @ LEVEL
    T[:3, 3] = [-0.35, 0.0, height]
    return T


def test_ray_map_inverts_the_lens() -> None:
    rays = ray_map(LENS, 2)
    assert rays.max_error_px < 1e-3
    px = LENS.project(
        np.column_stack([rays.centres[::37, ::41].reshape(-1, 2), np.ones(rays.centres[::37, ::41].size // 2)])
    )
    ys, xs = np.mgrid[0:480:37, 0:640:41]
    assert np.allclose(px, np.column_stack([xs.ravel(), ys.ravel()]), atol=1e-3)


@pytest.mark.parametrize("dictionary", ["DICT_7X7_100", "DICT_APRILTAG_36h11"])
def test_detected_corners_match_the_projected_truth(dictionary: str) -> None:
    markers = []
    for k, (x, y, yaw) in enumerate([(0.25, 0.14, 0.3), (0.35, -0.2, 1.1), (0.05, -0.12, -0.6)]):
        T = np.eye(4)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:3, 3] = [x, y, 0.0]
        markers.append(Marker(k + 1, 0.1, T, dictionary))
    scene = make_scene(Room(-1.0, 2.0, -1.5, 1.5, seed=3), markers)
    world_T_cam = _camera(35.0, 0.45)
    img = expose(
        render_linear(scene, ray_map(LENS, 4), [world_T_cam]),
        Sensor(psf_sigma_px=0.0, gamma=1.0, read_noise_e=0.0, full_well_e=1e12),
        np.random.default_rng(0),
    )
    cam = CameraModel(LENS.fx, LENS.fy, LENS.cx, LENS.cy, LENS.dist, LENS.width, LENS.height)
    det = MarkerDetector(DetectorConfig(dictionary=dictionary, marker_size_m=0.1))
    found = det.detect(img, cam, 0)
    assert set(found.ids) == {1, 2, 3}
    for d in found.detections:
        truth = true_corners_px(LENS, world_T_cam, markers[d.marker_id - 1])
        assert truth is not None
        err = np.linalg.norm(d.corners_px - truth, axis=1)
        assert err.max() < 0.3, (d.marker_id, err)
        assert np.sqrt(np.mean(err**2)) < 0.15, (d.marker_id, err)


def test_edges_blurred_in_linear_light_and_gamma_encoded_are_found_on_the_true_outline() -> None:
    """A camera blurs in linear light and stores sRGB-like grey levels: the half-way crossing of every
    edge then lies on the ink side, the outline shrinks (0.3-0.4 px here). The detector measures that
    bias from the border's width (``border_bias_px``) and widens the outline by it; on a linear
    picture it measures none and moves nothing."""
    markers = []
    for k, (x, y, yaw) in enumerate([(0.25, 0.14, 0.3), (0.35, -0.2, 1.1), (0.05, -0.12, -0.6)]):
        T = np.eye(4)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:3, 3] = [x, y, 0.0]
        markers.append(Marker(k + 1, 0.1, T))
    scene = make_scene(Room(-1.0, 2.0, -1.5, 1.5, seed=3), markers)
    world_T_cam = _camera(35.0, 0.45)
    linear = render_linear(scene, ray_map(LENS, 4), [world_T_cam])
    cam = CameraModel(LENS.fx, LENS.fy, LENS.cx, LENS.cy, LENS.dist, LENS.width, LENS.height)

    def inward(gamma: float, ring_bias: bool) -> float:
        img = expose(linear, Sensor(psf_sigma_px=0.7, gamma=gamma), np.random.default_rng(1))
        det = MarkerDetector(DetectorConfig(marker_size_m=0.1))
        det._edge = replace(det._edge, ring_bias=ring_bias)
        out = []
        for d in det.detect(img, cam, 0).detections:
            truth = true_corners_px(LENS, world_T_cam, markers[d.marker_id - 1])
            toward = truth.mean(axis=0) - truth
            out += list(np.sum((d.corners_px - truth) * toward, axis=1) / np.linalg.norm(toward, axis=1))
        assert len(out) == 12
        return float(np.mean(out))

    assert inward(2.2, False) > 0.25  # the bias is there ...
    assert abs(inward(2.2, True)) < 0.1  # ... and measured away
    assert abs(inward(1.0, True) - inward(1.0, False)) < 0.03  # a linear picture: nothing to take away


def test_a_marker_too_small_to_read_its_border_is_widened_by_the_frames_bias_in_pixels() -> None:
    """The blur under a gamma moves every edge by the same few tenths of a pixel, whatever the marker's
    size: a far, foreshortened marker whose cells are too small to read its border's width takes the
    bias the near one measured, in pixels. (In border cells, as before, it was under-corrected by its
    cells' smaller size: the robustness matrix's corridors came out 3-5 % long.)"""
    near = np.eye(4)
    near[:3, 3] = [0.05, 0.0, 0.0]
    far = np.eye(4)
    far[:3, 3] = [0.55, 0.05, 0.0]
    markers = [Marker(1, 0.1, near), Marker(2, 0.1, far)]
    scene = make_scene(Room(-1.0, 2.5, -1.5, 1.5, seed=4), markers)
    world_T_cam = _camera(22.0, 0.35)
    linear = render_linear(scene, ray_map(LENS, 4), [world_T_cam])
    cam = CameraModel(LENS.fx, LENS.fy, LENS.cx, LENS.cy, LENS.dist, LENS.width, LENS.height)
    img = expose(linear, Sensor(psf_sigma_px=0.7, gamma=2.2), np.random.default_rng(2))

    def inward(ring_bias: bool) -> dict[int, float]:
        det = MarkerDetector(DetectorConfig(marker_size_m=0.1))
        det._edge = replace(det._edge, ring_bias=ring_bias)
        out = {}
        for d in det.detect(img, cam, 0).detections:
            truth = true_corners_px(LENS, world_T_cam, markers[d.marker_id - 1])
            toward = truth.mean(axis=0) - truth
            out[d.marker_id] = float(
                np.mean(np.sum((d.corners_px - truth) * toward, axis=1) / np.linalg.norm(toward, axis=1))
            )
        assert set(out) == {1, 2}
        return out

    # the far marker's cells, across its foreshortened sides, are under the 5 px the border needs
    found = MarkerDetector(DetectorConfig(marker_size_m=0.1)).detect(img, cam, 0)
    c = {d.marker_id: d.corners_px for d in found.detections}
    assert min(np.linalg.norm(c[2] - np.roll(c[2], -1, axis=0), axis=1)) / 9 < 5.0
    assert min(np.linalg.norm(c[1] - np.roll(c[1], -1, axis=0), axis=1)) / 9 > 5.0
    before, after = inward(False), inward(True)
    assert before[2] > 0.2 and before[1] > 0.2
    assert abs(after[1]) < 0.1
    assert abs(after[2]) < 0.08, (before, after)  # in cells it took 0.12 px, a third of its bias
