"""The lens model applied the same way everywhere (issue 11): corners undistorted for the graph's factors
(a camera with k3, whose distortion Cal3DS2 cannot hold) come back to the same pixels through OpenCV's
projection, also in the corners of a wide, strongly distorted picture, where OpenCV's default of five
iterations was up to 2 px off."""

from __future__ import annotations

import cv2
import numpy as np

from slam.factors import GraphCamera
from slam.projection import undistort_px
from tellonav.camera import CameraModel

WIDE = CameraModel(700.0, 703.0, 466.0, 377.0, (-0.28, 0.09, -0.001, 0.0011, -0.014), 960, 720)


def _grid() -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(0, 959, 25), np.linspace(0, 719, 19))
    return np.column_stack([xs.ravel(), ys.ravel()])


def test_undistortion_converges_in_the_corners_of_a_wide_lens() -> None:
    px = _grid()
    normalised = undistort_px(WIDE, px)
    back = WIDE.project(np.column_stack([normalised, np.ones(len(px))]))
    assert np.abs(back - px).max() < 1e-4
    default = cv2.undistortPoints(px.reshape(-1, 1, 2), WIDE.K, WIDE.D).reshape(-1, 2)
    assert np.abs(WIDE.project(np.column_stack([default, np.ones(len(px))])) - px).max() > 0.5  # what it was


def test_graph_measurements_are_the_converged_undistorted_pixels() -> None:
    graph = GraphCamera(WIDE)
    assert not graph.exact  # k3: the graph's pinhole sees undistorted corners
    px = _grid()
    und = graph.measurements(px)
    normalised = (und - [WIDE.cx, WIDE.cy]) / [WIDE.fx, WIDE.fy]
    assert np.abs(WIDE.project(np.column_stack([normalised, np.ones(len(px))])) - px).max() < 1e-4
