"""Projection maths the estimator's parts share. Pure numpy and OpenCV; no gtsam.

Points are given in one fixed frame (called ``world`` here; the estimator passes its graph frame) and
seen from ``cam_T_world``; pixels are distorted, through the camera's OpenCV lens model. Perturbations
are on the right of ``world_T_cam``, rotation then translation (gtsam's order).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from tellonav.camera import CameraModel
from tellonav.geometry import Transform

UP = np.array([0.0, 0.0, 1.0])  # world z
# OpenCV's undistortion stops after 5 iterations by default: with a wide or strongly distorted lens (a k3
# term, 700 px focal length on 960 x 720) that leaves the image's corners up to 2 px off, while
# projectPoints, which puts them back, is exact. Iterate until converged (it stops as soon as it is).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)


def undistort_px(camera: CameraModel, px: np.ndarray, to_pixels: bool = False) -> np.ndarray:
    """Distorted pixels (N, 2) undistorted through the camera's full OpenCV lens model, converged:
    normalised image coordinates (x/z, y/z), or undistorted pixels with ``to_pixels``."""
    pts = np.asarray(px, dtype=np.float64).reshape(-1, 1, 2)
    new_k = camera.K if to_pixels else None
    return cv2.undistortPoints(pts, camera.K, camera.D, None, None, new_k, UNDISTORT_CRITERIA).reshape(-1, 2)


def projection_jacobian(camera: CameraModel, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d pixels / d xi (2N, 6) for ``world_T_cam * Exp(xi)``, and the pixels (N, 2), of camera-frame points."""
    px, d_px = cv2.projectPoints(points_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.D)
    jac_point = np.asarray(d_px)[:, 3:6]  # d pixel / d point (camera frame), stacked (2N, 3)
    n = points_cam.shape[0]
    skew = np.zeros((n, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -points_cam[:, 2], points_cam[:, 1], -points_cam[:, 0]
    skew -= np.transpose(skew, (0, 2, 1))
    jac_point = jac_point.reshape(n, 2, 3)
    # world_T_cam Exp(xi): p_cam' = Exp(-xi) p_cam ≈ p_cam + [p_cam]x w - v
    return np.concatenate([jac_point @ skew, -jac_point], axis=2).reshape(2 * n, 6), px.reshape(-1, 2)


def reprojection_px(camera: CameraModel, cam_T_world: Transform, world_points: np.ndarray) -> np.ndarray:
    """Distorted pixels (N, 2) of world points seen from ``cam_T_world``."""
    px, _ = cv2.projectPoints(
        np.asarray(world_points, dtype=np.float64).reshape(-1, 1, 3),
        cam_T_world.rvec(),
        cam_T_world.t,
        camera.K,
        camera.D,
    )
    return px.reshape(-1, 2)


def marker_rms_px(
    camera: CameraModel, cam_T_world: Transform, world_corners: np.ndarray, corners_px: np.ndarray
) -> float:
    """RMS reprojection error (px) of one marker's corners seen from ``cam_T_world``; inf if one is behind."""
    if np.any(cam_T_world.apply(world_corners)[:, 2] <= 0):
        return math.inf
    px = reprojection_px(camera, cam_T_world, world_corners)
    return float(np.sqrt(np.mean(np.sum((px - corners_px) ** 2, axis=1))))


def up_in_cam(roll_rad: float, pitch_rad: float, body_T_cam: Transform) -> np.ndarray:
    """World up (z) expressed in the camera frame for a body with this roll and pitch (yaw irrelevant)."""
    world_R_body = Transform.from_rpy(roll_rad, pitch_rad, 0.0).R
    return body_T_cam.R.T @ (world_R_body.T @ UP)


def tilt_rad(direction: np.ndarray, axis: np.ndarray = UP) -> float:
    """The angle (rad) between two unit vectors."""
    return math.acos(max(-1.0, min(1.0, float(direction @ axis))))
