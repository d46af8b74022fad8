"""The output world frame and the poses given in it. Pure; no gtsam (the chain baseline uses it too).

``world`` is the origin marker's frame (floor mount) or that frame turned +90 deg about its x axis (wall
mount). An estimator works in its own ``internal`` frame: a prior map's world, or the frame of the marker
that anchored it (with the mount) until the origin is seen; when the origin appears later every output
is re-expressed in its frame through ``world_T_internal``.
"""

from __future__ import annotations

import math

import numpy as np

from slam.types import PoseEstimate
from tellonav.geometry import Transform, adjoint, rot_x


def mount_transform(mount: str) -> Transform:
    """``world_T_marker`` of the origin marker: identity on the floor, +90 deg about x on a wall."""
    return Transform.identity() if mount == "floor" else Transform(rot_x(math.pi / 2), np.zeros(3))


def world_T_internal(
    origin_id: int,
    mount: str,
    anchor_id: int | None,
    internal_T_origin: Transform | None,
    fixed: bool = False,
    level: bool = False,
) -> Transform:
    """The internal frame in ``world``: identity while the origin itself anchors (or nothing does, or a
    prior map ``fixed`` the world), else the origin's ``internal_T_marker`` turned into the world.

    ``level`` (every marker on the floor, the internal z its normal): the world keeps the internal z and
    takes only the origin's position and heading. The origin's own estimated tilt is one marker's noise
    (a degree or so, see ``EstimatorConfig.floor_sigma_rad``); tilting the world by it would lever every
    height (1 deg is 5 cm at 3 m)."""
    if fixed or anchor_id in (None, origin_id) or internal_T_origin is None:
        return Transform.identity()
    if level and mount == "floor":
        x = internal_T_origin.R[:, 0]
        internal_T_origin = Transform.from_rpy(0.0, 0.0, math.atan2(x[1], x[0]), internal_T_origin.t)
    return mount_transform(mount) * internal_T_origin.inverse()


def pose_estimate(
    stamp_ns: int,
    world_T_cam: Transform,
    covariance_cam: np.ndarray,
    body_T_cam: Transform,
    markers_seen: tuple[int, ...],
    keyframe: bool = False,
    reprojection_rms_px: float = float("nan"),
) -> PoseEstimate:
    """The camera's pose in ``world`` and the body's with it; the covariance of ``world_T_cam`` (cam frame,
    right perturbation) carried to the body frame by the camera mount's adjoint."""
    adj = adjoint(body_T_cam)
    return PoseEstimate(
        stamp_ns=stamp_ns,
        world_T_body=world_T_cam * body_T_cam.inverse(),
        world_T_cam=world_T_cam,
        covariance_body=adj @ covariance_cam @ adj.T,
        covariance_cam=covariance_cam,
        markers_seen=markers_seen,
        keyframe=keyframe,
        reprojection_rms_px=reprojection_rms_px,
    )
