"""A marker that comes into view edge-on must not make iSAM2's system indeterminate (issue 11).

Noisy corners of a marker seen ~89 deg from its normal fit no square: IPPE returns poses that miss them
by tens of pixels, some BEHIND the camera, where gtsam's corner factors have zero Jacobians (cheirality),
so a marker entering with one had six free degrees of freedom. Before the fix 9 of the 24 cases below
threw "Indeterminate linear system"; a new marker now waits for a view that fits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam.config import EstimatorConfig
from slam.confirm import Confirmation
from slam.detect import DetectorConfig, detections_from_corners
from slam.estimator import MarkerSlam
from slam.synthetic import look_at
from slam.types import PoseCandidate
from tellonav.camera import CameraModel
from tellonav.geometry import Transform
from tellonav.markers import marker_corners

# a wide lens with a k3 term (the graph then works on undistorted corners)
WIDE = CameraModel(
    690.0, 688.0, 486.0, 362.0, (-0.27, 0.09, 0.0008, -0.0012, -0.012), 960, 720, "wide", Transform.identity()
)
SIZE_M = 0.1
START = np.array([0.0, -1.0, 0.5])
WALL_AT = np.array([0.6, 0.9, 0.3])


def facing(normal: np.ndarray, position: np.ndarray) -> Transform:
    """``world_T_marker`` of a marker whose z is ``normal`` (x horizontal)."""
    z = normal / np.linalg.norm(normal)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return Transform(np.column_stack([x, np.cross(z, x), z]), position)


def edge_on_wall(angle_deg: float) -> Transform:
    """The wall marker, its normal ``angle_deg`` from the line of sight of the first camera."""
    los = (WALL_AT - START) / np.linalg.norm(WALL_AT - START)
    side = np.cross(los, [0.0, 0.0, 1.0])
    a = math.radians(angle_deg)
    return facing(-math.cos(a) * los - math.sin(a) * side / np.linalg.norm(side), WALL_AT)


def flight(seed: int, wall: Transform, cams: list[Transform]):
    """Detections (1.5 px seeded noise) of a floor marker at the origin and the wall marker."""
    rng = np.random.default_rng(seed)
    cfg = DetectorConfig(marker_size_m=SIZE_M)
    for i, world_T_cam in enumerate(cams):
        corners = {}
        for marker_id, world_T_marker in ((1, Transform.identity()), (2, wall)):
            px = WIDE.project(world_T_cam.inverse().apply(world_T_marker.apply(marker_corners(SIZE_M))))
            corners[marker_id] = px + rng.normal(0.0, 1.5, px.shape)
        yield detections_from_corners(corners, WIDE, (i + 1) * 33_000_000, (WIDE.width, WIDE.height), cfg)


def creeping(n: int, start: np.ndarray = START) -> list[Transform]:
    return [look_at(start + [0.0, 0.003 * i, 0.0], np.array([0.2, 0.4, 0.0])) for i in range(n)]


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("floor", [False, True])
def test_an_edge_on_marker_never_makes_the_system_indeterminate(seed: int, floor: bool) -> None:
    slam = MarkerSlam(WIDE, EstimatorConfig(floor=floor))
    for fd in flight(seed, edge_on_wall(89.5), creeping(30)):
        slam.update(fd, None)  # raised RuntimeError (indeterminate system) before the fix
    assert 1 in slam.current_map().ids


def test_the_edge_on_marker_enters_from_a_view_that_fits() -> None:
    wall = edge_on_wall(89.5)
    # then from the side the wall faces: the marker ~60 deg from the line of sight
    later = creeping(40, START + np.array([-0.9, 0.4, 0.0]))
    slam = MarkerSlam(WIDE, EstimatorConfig())
    for fd in flight(3, wall, creeping(30) + later):
        slam.update(fd, None)
    assert slam.rejections.get((2, "edge_on"), 0) > 0
    mapped = slam.current_map()
    assert 2 in mapped.ids
    assert mapped.marker(2).world_T_marker.distance_to(wall) < 0.05


def test_a_candidate_behind_the_camera_or_missing_its_corners_does_not_fit() -> None:
    confirmation = Confirmation(EstimatorConfig())
    ahead = Transform.from_rpy(0.2, 0.1, 0.0, [0.0, 0.0, 1.0])
    assert confirmation.fits(PoseCandidate(ahead, 0.8), SIZE_M)
    assert not confirmation.fits(PoseCandidate(ahead, 32.0), SIZE_M)  # misfit
    behind = Transform.from_rpy(0.2, 0.1, 0.0, [0.0, 0.0, -0.6])
    assert not confirmation.fits(PoseCandidate(behind, 0.8), SIZE_M)
