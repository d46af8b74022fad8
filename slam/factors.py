"""gtsam building blocks shared by the incremental and the batch estimator. Pure.

Keys: ``marker_key(id, generation)`` holds ``marker_T_world`` of a marker (the INVERSE of its world pose,
so that ``ProjectionFactorPPPCal3DS2`` composes ``marker_T_world * world_T_cam = marker_T_cam`` in C++),
``corner_key(id, j)`` the corner j of that marker in its own frame (held by a tight prior: it is a
constant), ``keyframe_key(k)`` / ``frame_key(i)`` ``world_T_cam`` of keyframe k / frame i,
``heading_key(j)`` the state's yaw reference in heading window j (``slam.heading``). A marker
re-initialised after a suspected IPPE flip gets a new ``generation`` (fresh keys; the old ones stay in
iSAM2, held by a weak prior, since iSAM2 cannot drop a variable). ``world`` here is whatever frame the
graph is built in (the estimator's internal frame). Cam optical, metres, radians.
"""

from __future__ import annotations

import gtsam
import gtsam_unstable
import numpy as np

from slam.projection import undistort_px
from tellonav.camera import CameraModel
from tellonav.geometry import Transform, adjoint
from tellonav.markers import marker_corners

CORNER_PRIOR_SIGMA_M = 1e-6


_GEN_SHIFT = 36  # generation bits above any marker id (ids < 2**32)


def marker_key(marker_id: int, generation: int = 0) -> int:
    return gtsam.symbol("m", marker_id + (generation << _GEN_SHIFT))


def corner_key(marker_id: int, j: int, generation: int = 0) -> int:
    return gtsam.symbol("p", 4 * marker_id + j + (generation << (_GEN_SHIFT + 2)))


def keyframe_key(k: int) -> int:
    return gtsam.symbol("c", k)


def frame_key(i: int) -> int:
    return gtsam.symbol("f", i)


def heading_key(j: int) -> int:
    """``internal_T_imu`` of heading window j (``slam.heading``)."""
    return gtsam.symbol("h", j)


def to_pose3(pose: Transform) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(pose.R), pose.t)


def from_pose3(p: gtsam.Pose3) -> Transform:
    return Transform(p.rotation().matrix(), p.translation())


def cal3ds2_exact(camera: CameraModel) -> bool:
    """True when Cal3DS2 (k1 k2 p1 p2) represents the camera's distortion exactly (k3 and beyond are 0)."""
    return all(abs(v) == 0.0 for v in camera.dist[4:])


class GraphCamera:
    """The camera as the graph sees it: Cal3DS2 with the real distortion when it is exact (k3 = 0),
    otherwise an undistorted pinhole and corners undistorted by OpenCV's full model beforehand."""

    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        self.exact = cal3ds2_exact(camera)
        d = (list(camera.dist) + [0.0] * 4)[:4] if self.exact else [0.0] * 4
        self.calibration = gtsam.Cal3DS2(camera.fx, camera.fy, 0.0, camera.cx, camera.cy, d[0], d[1], d[2], d[3])

    def measurements(self, corners_px: np.ndarray) -> np.ndarray:
        """Corners (4, 2) as the graph's factors expect them (pixels)."""
        c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 2)
        if self.exact:
            return c
        return undistort_px(self.camera, c, to_pixels=True)


def corner_noise(sigma_px: float, huber_k: float) -> gtsam.noiseModel.Base:
    base = gtsam.noiseModel.Isotropic.Sigma(2, sigma_px)
    if huber_k <= 0:
        return base
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), base)


def add_marker_variables(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    marker_id: int,
    size_m: float,
    world_T_marker: Transform,
    generation: int = 0,
) -> None:
    """The marker's pose node and its four constant corner points (with their tight priors)."""
    values.insert(marker_key(marker_id, generation), to_pose3(world_T_marker.inverse()))
    noise = gtsam.noiseModel.Isotropic.Sigma(3, CORNER_PRIOR_SIGMA_M)
    for j, c in enumerate(marker_corners(size_m)):
        values.insert(corner_key(marker_id, j, generation), c)
        graph.add(gtsam.PriorFactorPoint3(corner_key(marker_id, j, generation), c, noise))


def add_corner_factors(
    graph: gtsam.NonlinearFactorGraph,
    cam_key: int,
    marker_id: int,
    corners_px: np.ndarray,
    calibration: gtsam.Cal3DS2,
    noise: gtsam.noiseModel.Base,
    generation: int = 0,
) -> None:
    for j in range(4):
        graph.add(
            gtsam_unstable.ProjectionFactorPPPCal3DS2(
                np.asarray(corners_px[j], dtype=np.float64),
                noise,
                marker_key(marker_id, generation),
                cam_key,
                corner_key(marker_id, j, generation),
                calibration,
            )
        )


def marker_prior(key: int, world_T_marker: Transform, noise: gtsam.noiseModel.Base) -> gtsam.NonlinearFactor:
    """A prior on a marker node (which holds ``marker_T_world``) at ``world_T_marker``."""
    return gtsam.PriorFactorPose3(key, to_pose3(world_T_marker.inverse()), noise)


def marker_inverse_covariance(world_T_marker: Transform, cov_world_T_marker: np.ndarray) -> np.ndarray:
    """Covariance of ``marker_T_world`` (right perturbation) from that of ``world_T_marker``.

    ``(T Exp(a))^-1 = Exp(-a) T^-1 = T^-1 Exp(-Ad(T) a)``, so the covariance maps by Ad(T); the same
    holds the other way round (``marker_covariance_from_inverse``).
    """
    adj = adjoint(world_T_marker)
    return adj @ cov_world_T_marker @ adj.T


def marker_covariance_from_inverse(marker_T_world: Transform, cov_marker_T_world: np.ndarray) -> np.ndarray:
    """Covariance of ``world_T_marker`` (right perturbation, marker frame) from that of its inverse."""
    return marker_inverse_covariance(marker_T_world, cov_marker_T_world)


def floor_factors(
    graph: gtsam.NonlinearFactorGraph,
    marker_id: int,
    floor_z_m: float,
    sigma_rad: float,
    sigma_m: float,
    generation: int = 0,
) -> None:
    """The marker lies flat on the plane world z = floor_z_m: its z axis is world z, and its world
    position's z is ``floor_z_m``.

    The node holds ``marker_T_world``, whose own translation is ``-R^T`` times the world position: a prior
    on that translation's z would let a small residual tilt lever the height (0.1 deg at 17 m is 3 cm),
    so the height is a factor on the world position itself (a small Python factor, one per marker).
    """
    ez = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    key = marker_key(marker_id, generation)
    graph.add(gtsam.AttitudeFactorPose3(key, ez, gtsam.noiseModel.Isotropic.Sigma(2, sigma_rad), ez))
    graph.add(marker_height_factor(key, floor_z_m, sigma_m))


def marker_height_factor(key: int, z_m: float, sigma_m: float) -> gtsam.NonlinearFactor:
    """World z of a marker whose node holds ``marker_T_world`` (right perturbation ``X Exp(w, v)``)."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[np.ndarray] | None) -> np.ndarray:
        marker_T_world = values.atPose3(this.keys()[0])
        marker_R_world = marker_T_world.rotation().matrix()
        world_t_marker = -marker_R_world.T @ marker_T_world.translation()
        if jacobians is not None:
            # (X Exp xi)^-1 = Exp(-xi) X^-1: its translation is p + [p]x w - v
            p = world_t_marker
            jacobians[0] = np.array([[-p[1], p[0], 0.0, 0.0, 0.0, -1.0]], order="F")
        return np.array([world_t_marker[2] - z_m])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, sigma_m), [key], error)


def attitude_factor(cam_key: int, up_cam: np.ndarray, sigma_rad: float) -> gtsam.NonlinearFactor:
    return gtsam.AttitudeFactorPose3(
        cam_key,
        gtsam.Unit3(np.array([0.0, 0.0, 1.0])),
        gtsam.noiseModel.Isotropic.Sigma(2, sigma_rad),
        gtsam.Unit3(up_cam),
    )


def height_factor(cam_key: int, cam_z_m: float, sigma_m: float) -> gtsam.NonlinearFactor:
    """The camera's world z (from the ToF range); x and y left free."""
    return gtsam.PoseTranslationPrior3D(
        cam_key, np.array([0.0, 0.0, cam_z_m]), gtsam.noiseModel.Diagonal.Sigmas(np.array([1e3, 1e3, sigma_m]))
    )


def motion_factor(key0: int, key1: int, cam0_T_cam1: Transform, covariance: np.ndarray) -> gtsam.NonlinearFactor:
    """Odometry between two camera nodes (``world_T_cam``): ``cam0_T_cam1`` with a Gaussian covariance."""
    return gtsam.BetweenFactorPose3(
        key0, key1, to_pose3(cam0_T_cam1), gtsam.noiseModel.Gaussian.Covariance(np.asarray(covariance))
    )
