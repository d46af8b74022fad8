"""The estimator's motion model (the state's velocity), its adaptive corner noise, the floor's height
factor and the Gauss-Newton guards, on seeded synthetic projections of the thesis course."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from test_slam_estimator import CAM, floor_path, frames_for, run, u9

from slam import factors
from slam.estimator import EstimatorConfig, MarkerSlam
from slam.evaluate import ate_rmse
from slam.localise import Localiser
from slam.motion import velocity_delta
from slam.projection import reprojection_px
from tellonav.camera import body_T_cam_from_tilt
from tellonav.geometry import Transform, adjoint, rot_z, so3_log
from tellonav.markers import marker_corners


@pytest.fixture(scope="module")
def noisy_frames():
    course = u9()
    return course, frames_for(course, floor_path(course, step=0.01), seed=11, noise_px=1.5)


def _ate(est, ref) -> float:
    return _positions_ate([e.world_T_cam for e in est], ref)


def _positions_ate(est: list[Transform], ref: list[Transform]) -> float:
    return ate_rmse(np.array([T.t for T in est]), np.array([T.t for T in ref]), align=False)


def test_the_velocity_smooths_the_per_frame_noise(noisy_frames):
    _, frames = noisy_frames
    plain = MarkerSlam(CAM, EstimatorConfig(use_velocity=False))
    est0, ref0 = run(plain, frames, with_state=True)
    moving = MarkerSlam(CAM, EstimatorConfig())
    est1, ref1 = run(moving, frames, with_state=True)
    assert len(est1) == len(est0) > 0.9 * len(frames)
    assert moving.velocity_trusted
    a0, a1 = _ate(est0, ref0), _ate(est1, ref1)
    # Online the error is mostly the young map's, which every frame shares; the frame-to-frame jitter
    # is what the motion model removes.
    assert a1 < a0, (a0, a1)

    def jitter(est) -> float:
        p = np.array([e.world_T_cam.t for e in est])
        return float(np.sqrt(np.mean(np.sum(np.diff(p, 2, axis=0) ** 2, axis=1))))

    assert jitter(est1) < 0.5 * jitter(est0), (jitter(est0), jitter(est1))
    # the filtered covariance is the tighter one too
    sd0 = np.median([math.sqrt(e.covariance_cam[5, 5]) for e in est0])
    sd1 = np.median([math.sqrt(e.covariance_cam[5, 5]) for e in est1])
    assert sd1 < 0.7 * sd0
    # the batch links consecutive frames by the same velocity
    _, p0 = plain.batch_optimize(frame_covariances=False)
    _, p1 = moving.batch_optimize(frame_covariances=False)
    b0 = _positions_ate([p.world_T_cam for p in p0], ref0)
    b1 = _positions_ate([p.world_T_cam for p in p1], ref1)
    assert b1 < 0.8 * b0, (b0, b1)


def test_a_velocity_that_contradicts_the_corners_is_gated_out():
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.03), seed=12, noise_px=0.3)  # ~0.9 m/s
    honest = MarkerSlam(CAM, EstimatorConfig(use_velocity=False))
    est0, ref0 = run(honest, frames, with_state=True)
    stuck = MarkerSlam(CAM, EstimatorConfig())
    est1, ref1 = run(stuck, frames, with_state=True, velocity=False)  # the state says it stands still
    assert len(est1) == len(est0)
    assert _ate(est1, ref1) < 1.2 * _ate(est0, ref0) + 0.002
    # where the drone really moves it is never fused (only where the path slows to a turn), and after
    # velocity_check_frames of that the velocity is no longer used at all, nor in the batch
    assert sum(f.motion_from is not None for f in stuck._frames) < 0.1 * len(frames)
    assert not stuck.velocity_trusted and honest.velocity_trusted
    late = [f for f in stuck._frames[stuck.config.velocity_check_frames + 5 :]]
    assert late and all(f.motion_from is None for f in late)
    _, poses = stuck.batch_optimize(frame_covariances=False)
    assert _positions_ate([p.world_T_cam for p in poses], ref1) < 0.02


def test_the_corner_noise_follows_the_residuals():
    course = u9()
    cams = floor_path(course, step=0.01)
    for noise in (0.5, 2.0):
        slam = MarkerSlam(CAM, EstimatorConfig(corner_sigma_px=1.0))
        run(slam, frames_for(course, cams, seed=13, noise_px=noise), with_state=True)
        # pooled PnP residuals per coordinate: the noise's per-axis sigma, plus a little map error
        assert noise * 0.9 < slam.corner_sigma_px < noise * 1.2, (noise, slam.corner_sigma_px)
    fixed = MarkerSlam(CAM, EstimatorConfig(corner_sigma_px=1.0, adapt_corner_sigma=False))
    run(fixed, frames_for(course, cams, seed=13, noise_px=2.0), with_state=True)
    assert fixed.corner_sigma_px == 1.0


def test_velocity_delta_is_the_body_velocity_in_the_camera():
    delta, cov = velocity_delta((0.3, 0.0, 0.0), 0.1, CAM.body_T_cam, 0.05, 1.0)
    # forward in the body is the camera's view direction, tilted down 10.5 deg: mostly +z (optical)
    assert np.allclose(CAM.body_T_cam.R @ delta.t, [0.03, 0.0, 0.0], atol=1e-12)
    assert delta.t[2] > 0.029 and np.allclose(delta.R, np.eye(3))
    # the body's covariance (0.1 rad, 5 mm per axis) carried to the camera through the mount's adjoint
    ad = adjoint(CAM.body_T_cam.inverse())
    assert np.allclose(cov, ad @ np.diag([0.01] * 3 + [0.005**2] * 3) @ ad.T)
    assert np.allclose(np.sqrt(np.diag(cov))[:3], 0.1)


def test_velocity_delta_expects_the_lever_arm_of_a_turn():
    """A camera 4 cm ahead of the body's centre, the body turning 0.1 rad about its z in place: the camera
    moves 4 mm sideways. The factor's covariance takes that move as part of the turn (chi-square: the
    turn's own 1 sigma), where the same turn with the camera standing still costs more; before, the lever
    arm was a translation error in every factor of a turn."""
    body_T_cam = body_T_cam_from_tilt(10.5, (0.04, 0.0, 0.0))
    _, cov = velocity_delta((0.0, 0.0, 0.0), 0.1, body_T_cam, 0.05, 1.0)
    turn = Transform(rot_z(0.1), np.zeros(3))
    cam0_T_cam1 = body_T_cam.inverse() * turn * body_T_cam
    info = np.linalg.inv(cov)

    def chi2(T: Transform) -> float:
        xi = np.concatenate([so3_log(T.R), T.t])  # small: the right perturbation to first order
        return float(xi @ info @ xi)

    assert np.linalg.norm(cam0_T_cam1.t) == pytest.approx(0.04 * 0.1, rel=0.01)
    assert chi2(cam0_T_cam1) == pytest.approx(1.0, abs=0.01)  # the 0.1 rad turn's own 1 sigma, nothing more
    # standing still while turning is what is off: (4 mm / 5 mm)^2 more
    assert chi2(Transform(cam0_T_cam1.R, np.zeros(3))) - chi2(cam0_T_cam1) == pytest.approx(0.64, abs=0.02)


def test_the_floor_height_factor_is_the_world_z_of_a_far_marker():
    # marker_T_world of a marker 17 m out, tilted 0.1 deg: the height is its world z, not a levered one
    world_T_marker = Transform.from_rpy(math.radians(0.1), 0.0, 0.3, [17.0, 2.0, 0.004])
    key = factors.marker_key(7)
    factor = factors.marker_height_factor(key, 0.0, 0.001)
    values = gtsam.Values()
    values.insert(key, factors.to_pose3(world_T_marker.inverse()))
    assert factor.unwhitenedError(values)[0] == pytest.approx(0.004, abs=1e-12)
    J = factor.linearize(values).jacobian()[0] * 0.001  # un-whiten
    e0 = factor.unwhitenedError(values)[0]
    num = []
    for i in range(6):
        d = np.zeros(6)
        d[i] = 1e-7
        v = gtsam.Values()
        v.insert(key, values.atPose3(key).retract(d))
        num.append((factor.unwhitenedError(v)[0] - e0) / 1e-7)
    assert np.allclose(J.ravel(), num, atol=1e-5)


def test_gauss_newton_from_a_wild_hypothesis_stays_finite():
    localiser = Localiser(CAM, EstimatorConfig())
    world_T_cam = Transform.from_rpy(math.pi, 0.0, 0.0, [0.0, 0.0, 1.0])  # looking straight down
    wp = marker_corners(0.0957)
    ip = reprojection_px(CAM, world_T_cam.inverse(), wp)
    # start 60 deg and half a metre off: capped steps, no NaN, and it converges
    start = Transform(world_T_cam.R @ Transform.from_rpy(1.0, 0.2, 0.0).R, world_T_cam.t + [0.5, 0.0, 0.2])
    T, cov = localiser.refine(start, wp, ip, None, sigma_px=1.0, iterations=30)
    assert np.all(np.isfinite(T.matrix())) and np.all(np.isfinite(cov))
    assert T.distance_to(world_T_cam) < 1e-3
    # degenerate: all four corners at one point; the step is singular and the last finite pose is kept
    T2, _ = localiser.refine(world_T_cam, np.repeat(wp[:1], 4, axis=0), np.repeat(ip[:1], 4, axis=0), None, 1.0)
    assert np.all(np.isfinite(T2.matrix()))
