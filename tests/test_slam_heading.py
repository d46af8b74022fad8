"""The state's yaw as the keyframes' heading reference (slam.heading): the attitude carried to a frame's
stamp, the factors' geometry and windows, and the drift they take out of a long corridor's map."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from test_slam_estimator import CAM, frames_for, run, state_for
from test_slam_estimator import ROOT as TESTS_ROOT

from slam import factors
from slam.config import EstimatorConfig
from slam.estimator import MarkerSlam
from slam.heading import HeadingFrames
from slam.motion import carry_attitude
from slam.projection import up_in_cam
from slam.synthetic import look_at_path
from tellonav.course import load_course
from tellonav.geometry import Transform
from tellonav.messages import TelloState

SIGMA = 0.01


def _state(stamp_ns: int, yaw_deg: float, roll_deg: float = 0.0) -> TelloState:
    return TelloState(
        stamp_ns, "2.0", math.radians(roll_deg), 0.0, math.radians(yaw_deg), (0.0, 0.0, 0.0),
        (0, 0, 9.81), 0.0, 0.0, 0.0, 1.0, 0.0, 20, 25,
    )  # fmt: skip


def _yaw_deg(rot: np.ndarray) -> float:
    return math.degrees(math.atan2(rot[1, 0], rot[0, 0]))


def test_the_attitude_is_interpolated_between_states_and_carried_on_past_the_last():
    s0, s1 = _state(0, 0.0), _state(100_000_000, 10.0)
    mid, sig_mid = carry_attitude(s0, s1, 50_000_000, SIGMA)
    assert _yaw_deg(mid) == pytest.approx(5.0, abs=1e-6)
    assert sig_mid == SIGMA  # both readings bound it
    ahead, sig_ahead = carry_attitude(s0, s1, 150_000_000, SIGMA)
    assert _yaw_deg(ahead) == pytest.approx(15.0, abs=1e-6)
    # half the carried 5 deg is added to the reading's sigma
    assert sig_ahead == pytest.approx(math.hypot(SIGMA, 0.5 * math.radians(5.0)))
    stale, sig_stale = carry_attitude(s0, s1, 900_000_000, SIGMA)
    assert _yaw_deg(stale) == pytest.approx(10.0, abs=1e-6) and sig_stale == SIGMA


def _solve(states: list[tuple[int, TelloState]], cfg: EstimatorConfig, yaw_guess_deg: list[float]):
    """Camera nodes held in position and against gravity only, their yaw left to the heading factors."""
    body_T_cam = CAM.body_T_cam
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    heading = HeadingFrames(cfg, body_T_cam)
    for k, ((stamp, st), guess) in enumerate(zip(states, yaw_guess_deg, strict=True)):
        key = factors.keyframe_key(k)
        world_T_cam = Transform.from_rpy(0.0, 0.0, math.radians(guess), [k * 0.5, 0.0, 1.0]) * body_T_cam
        values.insert(key, factors.to_pose3(world_T_cam))
        loose = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e3] * 3 + [1e-3] * 3))
        graph.add(gtsam.PriorFactorPose3(key, factors.to_pose3(world_T_cam), loose))
        graph.add(factors.attitude_factor(key, up_in_cam(st.roll_rad, st.pitch_rad, body_T_cam), SIGMA))
        heading.add(graph, values, key, stamp, st, world_T_cam)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    cams = [result.atPose3(factors.keyframe_key(k)).rotation().matrix() for k in range(len(states))]
    yaws = [_yaw_deg(c @ body_T_cam.R.T) for c in cams]
    return graph, result, yaws


def test_heading_factors_hold_the_yaw_the_state_reports_between_keyframes():
    cfg = EstimatorConfig()
    states = [(k * 1_000_000_000, _state(k * 1_000_000_000, yaw)) for k, yaw in enumerate((0.0, 30.0, -45.0))]
    # the camera nodes start 8-20 deg off what the state says; the heading factors turn them back
    _, result, yaws = _solve(states, cfg, [5.0, 10.0, -25.0])
    rel = [y - yaws[0] for y in yaws]
    assert rel[1] == pytest.approx(30.0, abs=0.05)
    assert rel[2] == pytest.approx(-45.0, abs=0.05)
    # one window (5 s) holds all three: one yaw reference node
    assert result.exists(factors.heading_key(0)) and not result.exists(factors.heading_key(1))


def test_a_window_past_its_span_gets_a_new_node_linked_by_the_drift_and_a_late_keyframe_does_not():
    cfg = EstimatorConfig(heading_window_ns=2_000_000_000)
    stamps = [0, 1_000_000_000, 2_500_000_000, 1_500_000_000]  # the last comes late, from an earlier frame
    states = [(t, _state(t, 10.0)) for t in stamps]
    graph, result, yaws = _solve(states, cfg, [0.0, 0.0, 0.0, 0.0])
    assert result.exists(factors.heading_key(1)) and not result.exists(factors.heading_key(2))
    links = [
        graph.at(i)
        for i in range(graph.size())
        if isinstance(graph.at(i), gtsam.BetweenFactorPose3)
        and set(graph.at(i).keys()) == {factors.heading_key(0), factors.heading_key(1)}
    ]
    assert len(links) == 1
    # every camera ends at the one yaw the state gave them all
    assert max(yaws) - min(yaws) == pytest.approx(0.0, abs=0.05)


def test_no_heading_factor_without_a_state_or_with_the_heading_off():
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pose = CAM.body_T_cam
    HeadingFrames(EstimatorConfig(), CAM.body_T_cam).add(graph, values, factors.keyframe_key(0), 0, None, pose)
    HeadingFrames(EstimatorConfig(use_heading=False), CAM.body_T_cam).add(
        graph, values, factors.keyframe_key(0), 0, _state(0, 0.0), pose
    )
    assert graph.size() == 0 and values.size() == 0


def test_bad_heading_settings_are_refused():
    from tellonav.errors import ConfigError

    with pytest.raises(ConfigError, match="heading"):
        EstimatorConfig(heading_drift_radps=0.0)
    with pytest.raises(ConfigError, match="heading"):
        EstimatorConfig(heading_window_ns=0)


@pytest.fixture(scope="module")
def corridor_frames():
    course = load_course(TESTS_ROOT / "config/courses/corridor30.yaml")
    ids = sorted(course.ids, key=lambda i: course.marker(i).world_T_marker.t[0])
    targets = [course.marker(i).world_T_marker.t for i in ids]
    cams = look_at_path(targets, [-0.6, 0.0, 0.0], 0.02, height_m=0.8)
    return course, frames_for(course, cams, seed=5, noise_px=1.5)


def _heading_error_deg(slam: MarkerSlam, course) -> float:
    """The map's heading error along the corridor: the angle between the line through its first and
    last markers, as mapped and as laid."""
    m = {e.marker_id: e.world_T_marker.t for e in slam.current_map().markers}
    ids = sorted(m, key=lambda i: course.marker(i).world_T_marker.t[0])
    est = m[ids[-1]] - m[ids[0]]
    true = course.marker(ids[-1]).world_T_marker.t - course.marker(ids[0]).world_T_marker.t
    return abs(math.degrees(math.atan2(est[1], est[0]) - math.atan2(true[1], true[0])))


def test_the_state_yaw_takes_the_heading_drift_out_of_a_long_corridor(corridor_frames):
    course, frames = corridor_frames
    errs = {}
    for use in (False, True):
        slam = MarkerSlam(CAM, EstimatorConfig(use_heading=use))
        est, _ = run(slam, frames, with_state=True)
        assert len(est) > 0.9 * len(frames)
        errs[use] = _heading_error_deg(slam, course)
    # the state here is the truth's attitude: the map's heading follows it, within the reading's
    # sigma (0.57 deg); without it, the corridor's hand-offs turn the map by several degrees
    assert errs[True] < 0.2 * errs[False], errs
    assert errs[True] < 1.0, errs


def test_the_state_is_the_truth_here():
    """The corridor test's states carry the camera's own yaw (a guard on the helper it relies on)."""
    world_T_cam = Transform.from_rpy(0.0, 0.0, 0.7, [1.0, 2.0, 0.9]) * CAM.body_T_cam
    st = state_for(world_T_cam, 0)
    assert st.yaw_rad == pytest.approx(0.7)
