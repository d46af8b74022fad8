"""``--floor`` against the corner bias of foreshortened floor markers, and the world it gives (issue 11).

The renders' (and real cameras') corners of a strongly foreshortened floor marker sit 0.05-0.12 px inside
the true outline, mostly along its short image axis: to the corners the marker looks slightly tilted and
farther away. Free, a marker's tilt takes that up; the old floor prior held it flat to 0.1 deg, which
pushed the bias into the positions and moved markers sideways. Here the bias is put on exact synthetic
corners, so the test needs no renderer.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from slam.config import EstimatorConfig
from slam.detect import DetectorConfig, detections_from_corners
from slam.estimator import MarkerSlam
from slam.synthetic import polyline_path, visible_corners
from slam.world import world_T_internal
from tellonav.camera import load_camera
from tellonav.course import load_course
from tellonav.geometry import Transform
from tellonav.messages import TelloState

ROOT = Path(__file__).resolve().parents[1]
CAM = load_camera(ROOT / "config/cameras/tello.yaml")


def foreshortened(px: np.ndarray, bias_px: float) -> np.ndarray:
    """Corners moved ``bias_px`` toward the quad's centre along its shorter image axis."""
    d = px - px.mean(axis=0)
    short_axis = np.linalg.svd(d, full_matrices=False)[2][-1]
    return px - bias_px * np.sign(d @ short_axis)[:, None] * short_axis[None, :]


@pytest.fixture(scope="module")
def biased_loop():
    """loop16 flown at 0.4 m round its first two sides and back, corners 0.3 px noise + 0.2 px bias."""
    course = load_course(ROOT / "config/courses/loop16.yaml")
    legs = np.array([[0.0, -1.2], [0.0, 1.4], [-0.6, 2.4], [1.4, 2.4], [1.4, 1.6], [0.0, 0.6]])
    cams = [T * CAM.body_T_cam for T in polyline_path(legs, 0.4, 0.02)]
    rng = np.random.default_rng(0)
    cfg = DetectorConfig(dictionary=course.dictionary, marker_size_m=course.marker_size_m)
    frames = []
    for i, world_T_cam in enumerate(cams):
        corners = {k: foreshortened(v, 0.2) for k, v in visible_corners(course, CAM, world_T_cam, rng, 0.3).items()}
        frames.append(detections_from_corners(corners, CAM, (i + 1) * 33_000_000, (CAM.width, CAM.height), cfg))
    return course, frames


def map_error_cm(course, frames, config: EstimatorConfig) -> float:
    """Mean marker position error (cm) of the batch map (what ``map build`` writes)."""
    slam = MarkerSlam(CAM, config)
    for fd in frames:
        slam.update(fd, None)
    batch, _ = slam.batch_optimize(covariances=False, frame_covariances=False)
    err = [m.world_T_marker.distance_to(course.marker(m.marker_id).world_T_marker) for m in batch.markers]
    assert len(err) >= 9
    return 100 * float(np.mean(err))


def test_floor_is_not_worse_than_no_floor_under_the_foreshortening_bias(biased_loop) -> None:
    course, frames = biased_loop
    free = map_error_cm(course, frames, EstimatorConfig())
    floor = map_error_cm(course, frames, EstimatorConfig(floor=True))
    flat_to_a_tenth = map_error_cm(course, frames, EstimatorConfig(floor=True, floor_sigma_rad=0.002))
    assert floor <= free
    assert floor < flat_to_a_tenth  # the old prior: the bias went into the positions


def test_the_floor_world_keeps_the_floor_normal_not_the_origins_own_tilt() -> None:
    # the origin, not the anchor, estimated 1 deg tilted: the world takes its position and heading only
    internal_T_origin = Transform.from_rpy(math.radians(1.0), 0.0, math.radians(30.0), [2.0, 1.0, 0.001])
    level = world_T_internal(1, "floor", 7, internal_T_origin, level=True)
    assert np.allclose(level.R[:, 2], [0.0, 0.0, 1.0])
    assert np.allclose(level.apply(internal_T_origin.t[None])[0], 0.0, atol=1e-12)
    heading = level * internal_T_origin
    assert math.degrees(math.atan2(heading.R[1, 0], heading.R[0, 0])) == pytest.approx(0.0, abs=1e-9)
    tilted = world_T_internal(1, "floor", 7, internal_T_origin)
    assert math.degrees(math.acos(tilted.R[2, 2])) == pytest.approx(1.0, abs=1e-6)
    # a marker on the floor 3 m away (1.1 m across the origin's x axis) keeps the floor's height only in
    # the level world; the origin's 1 deg puts it 1.9 cm off
    far = np.array([[5.0, 4.0, 0.001]])
    assert abs(level.apply(far)[0, 2]) < 1e-9
    assert abs(tilted.apply(far)[0, 2]) == pytest.approx(1.1 * math.sin(math.radians(1.0)), abs=0.002)


def test_a_loop_closure_is_not_taken_for_a_flip() -> None:
    """loop16 round and back past marker 1, 1.5 px noise on the biased corners, the old 0.1 deg floor
    prior (where it showed): the keyframe that sees marker 1 again leaves marker 16 misfitting after
    iSAM2's one step, and before the extra steps marker 16 was re-initialised as a flip there."""
    course = load_course(ROOT / "config/courses/loop16.yaml")
    legs = np.array([[0, -1.2], [0, 1.4], [-0.6, 2.4], [1.4, 2.4], [2.4, 1.0], [2.4, 0], [1.0, 0], [0, -1.0], [0, 0.6]])
    bodies = polyline_path(legs, 0.4, 0.03)
    rng = np.random.default_rng(4)
    cfg = DetectorConfig(dictionary=course.dictionary, marker_size_m=course.marker_size_m)
    slam = MarkerSlam(CAM, EstimatorConfig(floor=True, floor_sigma_rad=0.002))
    dt_s = 0.033
    for i, world_T_body in enumerate(bodies):
        world_T_cam = world_T_body * CAM.body_T_cam
        corners = {k: foreshortened(v, 0.2) for k, v in visible_corners(course, CAM, world_T_cam, rng, 1.5).items()}
        # the state a Tello would send: attitude, and the body's velocity by central differences
        a, b = bodies[max(i - 1, 0)].t, bodies[min(i + 1, len(bodies) - 1)].t
        steps = min(i + 1, len(bodies) - 1) - max(i - 1, 0)
        v_world = (b - a) / (steps * dt_s) if steps else np.zeros(3)
        roll, pitch, yaw = world_T_body.rpy()
        v_body = tuple(float(x) for x in world_T_body.R.T @ v_world)
        stamp = (i + 1) * 33_000_000
        state = TelloState(stamp, "2.0", roll, pitch, yaw, v_body, (0, 0, 9.81), 0.0, 0.0, 0.0, 1.0, 0.0, 20, 25)
        slam.update(detections_from_corners(corners, CAM, stamp, (CAM.width, CAM.height), cfg), state)
    assert 16 not in {i for _, i in slam.reinitialised}
    assert 16 in slam.current_map().ids
