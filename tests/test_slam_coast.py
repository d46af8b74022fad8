"""Dead reckoning across a gap with no marker in view (slam.motion ``coast``), and the markers first seen
after it entering the map (issue 11: on the robustness matrix's floor loops the estimator was lost at
every corner and the markers after it were never mapped)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
from test_slam_estimator import CAM, floor_path, frames_for, state_for, u9, velocities

from slam.estimator import EstimatorConfig, MarkerSlam
from slam.motion import MotionFilter, levelled, world_R_body
from tellonav.geometry import Transform, rot_z
from tellonav.messages import TelloState


def _state(world_T_body: Transform, stamp_ns: int, v_world, rng: np.random.Generator | None = None) -> TelloState:
    """What a Tello reports at this body pose (``state_for``); with ``rng`` as the SDK rounds it (whole
    degrees, whole dm/s) after a little sensor noise."""
    s = state_for(world_T_body * CAM.body_T_cam, stamp_ns, velocity_world_mps=v_world)
    if rng is None:
        return s
    attitude = (s.roll_rad, s.pitch_rad, s.yaw_rad)
    roll, pitch, yaw = (math.radians(round(math.degrees(a) + rng.normal(0, 0.2))) for a in attitude)
    v = np.round(10.0 * (np.asarray(s.velocity_mps) + rng.normal(0, 0.02, 3))) / 10.0
    return replace(s, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, velocity_mps=tuple(v))


def _turning_flight(n: int, dt_s: float, speed_mps: float, yaw_rate_radps: float) -> list[Transform]:
    """``world_T_body`` of a body flying forward at ``speed_mps`` while turning at ``yaw_rate_radps``."""
    poses, yaw, p = [], 0.0, np.array([0.0, 0.0, 0.8])
    for _ in range(n):
        poses.append(Transform(rot_z(yaw), p.copy()))
        p = p + dt_s * speed_mps * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        yaw += dt_s * yaw_rate_radps
    return poses


def test_the_coast_follows_a_turn_from_the_attitude_and_its_sigma_grows_with_the_gap():
    dt_ns = 33_000_000
    rng = np.random.default_rng(3)
    body = _turning_flight(91, dt_ns * 1e-9, 0.4, 0.5)  # 3 s, 1.2 m, a 86 deg turn
    cams = [b * CAM.body_T_cam for b in body]
    cfg = EstimatorConfig()
    motion = MotionFilter(cfg, CAM.body_T_cam)
    states = []
    for k, b in enumerate(body):
        yaw = b.rpy()[2]
        states.append(_state(b, k * dt_ns, 0.4 * np.array([math.cos(yaw), math.sin(yaw), 0.0]), rng))
    motion.track(0, cams[0], np.diag([1e-6] * 3 + [1e-6] * 3), 0, states[0])
    sigmas, errors = [], []
    for k in range(1, len(body)):
        p = motion.coast(k * dt_ns, states[k])
        assert p is not None and p.coasted and p.from_frame == 0
        sigmas.append(math.sqrt(np.trace(p.covariance[3:, 3:]) / 3))
        errors.append(float(np.linalg.norm(p.internal_T_cam.t - cams[k].t)))
        assert p.internal_T_cam.angle_to(cams[k]) < math.radians(2.0)  # the attitude, not a random walk
    # the velocity rounded to dm/s carries the camera round the turn within its sigma (3 s: 15 cm)
    assert max(errors) < 0.08, max(errors)
    assert all(e < 3 * s + 0.01 for e, s in zip(errors, sigmas, strict=True))
    assert all(b > a for a, b in itertools.pairwise(sigmas))
    assert 0.12 < sigmas[-1] < 0.2
    # the delta the batch links the frames by is the same motion, from the last located frame as the
    # state's gravity levels it (the batch holds that frame's tilt by its own corners and links)
    assert p.delta is not None
    up_cam = CAM.body_T_cam.R.T @ (world_R_body(states[0]).T @ np.array([0.0, 0.0, 1.0]))
    assert (levelled(cams[0], up_cam) * p.delta[0]).distance_to(p.internal_T_cam) < 1e-9


def test_the_coast_ends_without_a_state_or_past_its_limit():
    cfg = EstimatorConfig(coast_max_ns=1_000_000_000)
    motion = MotionFilter(cfg, CAM.body_T_cam)
    still = _state(Transform(np.eye(3), np.zeros(3)), 0, (0.0, 0.0, 0.0))
    motion.track(0, CAM.body_T_cam, np.eye(6) * 1e-6, 0, still)
    assert motion.coast(500_000_000, None) is None  # no state: nothing to reckon with
    assert motion.coast(900_000_000, replace(still, stamp_ns=900_000_000)) is not None
    assert motion.coast(1_100_000_000, replace(still, stamp_ns=1_100_000_000)) is None
    assert motion.coast(1_200_000_000, replace(still, stamp_ns=1_200_000_000)) is None  # ended for good
    unseeded = MotionFilter(cfg, CAM.body_T_cam)
    unseeded.track(0, CAM.body_T_cam, np.eye(6) * 1e-6, 0)  # a track without a state never coasts
    assert unseeded.coast(100_000_000, still) is None
    off = MotionFilter(EstimatorConfig(use_velocity=False), CAM.body_T_cam)
    off.track(0, CAM.body_T_cam, np.eye(6) * 1e-6, 0, still)
    assert off.coast(100_000_000, still) is None


def _gapped(frames, first: int, last: int):
    """The flight with no marker in view from frame ``first`` to ``last`` and, after it, only the
    markers not seen before it: the corner of a floor loop, where nothing mapped is in view again."""
    seen = {d.marker_id for fd, _ in frames[:first] for d in fd.detections}
    out = []
    for k, (fd, wTc) in enumerate(frames):
        if k >= first:
            keep = () if k < last else tuple(d for d in fd.detections if d.marker_id not in seen)
            fd = replace(fd, detections=keep)
        out.append((fd, wTc))
    return out, seen


def test_markers_first_seen_after_a_gap_enter_the_map():
    course = u9()
    frames = frames_for(course, floor_path(course, step=0.015), seed=21, noise_px=0.3)  # 0.45 m/s
    vel = velocities(frames)
    first = len(frames) // 3
    last = first + 45  # 1.5 s without a marker
    gapped, seen = _gapped(frames, first, last)
    after = {d.marker_id for fd, _ in gapped[last:] for d in fd.detections}
    assert after and not after & seen

    def fly(cfg: EstimatorConfig) -> tuple[MarkerSlam, list[float]]:
        rng = np.random.default_rng(5)
        slam = MarkerSlam(CAM, cfg)
        errs = []
        for (fd, wTc), v in zip(gapped, vel, strict=True):
            e = slam.update(fd, _state(wTc * CAM.body_T_cam.inverse(), fd.stamp_ns, v, rng))
            if e is not None:
                errs.append(e.world_T_cam.distance_to(wTc))
        return slam, errs

    lost, lost_errs = fly(EstimatorConfig(floor=True, coast_max_ns=0))
    assert not after & set(lost.current_map().ids)  # before: never mapped, never located again
    bridged, errs = fly(EstimatorConfig(floor=True))
    m = bridged.current_map()
    assert after <= set(m.ids)
    assert len(errs) > len(lost_errs) + 0.8 * (len(frames) - last)
    # each new marker where the dead reckoning puts it: the dm/s rounding of a 0.45 m/s velocity alone
    # is up to 0.05 m/s, 7.5 cm over the 1.5 s gap (its sigma), and nothing after the gap can tell
    off = [m.marker(i).world_T_marker.distance_to(course.marker(i).world_T_marker) for i in after]
    assert max(off) < 0.08, off
    # and the map says so: their covariance (translation, marker frame) covers the error, where a marker
    # mapped before the gap is held to millimetres
    sd = [math.sqrt(np.trace(m.marker(i).covariance[3:, 3:])) for i in after]
    assert all(e < 3 * s for e, s in zip(off, sd, strict=True)), (off, sd)
    assert min(sd) > 5 * max(math.sqrt(np.trace(m.marker(i).covariance[3:, 3:])) for i in seen - {1})
    assert np.sqrt(np.mean(np.square(errs))) < 0.05
    # the batch links the frame after the gap to the one before it by the dead reckoning
    bridges = [f for f in bridged._frames if f.motion_delta is not None and f.motion_from is not None]
    assert any(f.detections.stamp_ns - bridged._frames[f.motion_from].detections.stamp_ns > 1e9 for f in bridges)
    bmap, poses = bridged.batch_optimize(frame_covariances=False)
    assert after <= set(bmap.ids) and len(poses) >= len(errs) - 5


def test_the_coast_starts_from_the_states_tilt_not_the_corners():
    """The last frame before a gap sees one marker leaving the view, and its corners may tilt it by
    degrees; carried across a metre and a half flown blind that is centimetres of height. The coast
    starts from the state's gravity instead, and keeps the frame's heading."""
    dt_ns = 33_000_000
    body = _turning_flight(46, dt_ns * 1e-9, 0.5, 0.0)  # 1.5 s straight ahead, 0.75 m
    cams = [b * CAM.body_T_cam for b in body]
    states = [_state(b, k * dt_ns, (0.5, 0.0, 0.0)) for k, b in enumerate(body)]
    tipped = Transform(cams[0].R @ Transform.from_rpy(math.radians(3.0), 0.0, 0.0).R, cams[0].t)  # 3 deg off
    motion = MotionFilter(EstimatorConfig(), CAM.body_T_cam)
    motion.track(0, tipped, np.diag([1e-6] * 6), 0, states[0])
    end = motion.coast((len(body) - 1) * dt_ns, states[-1])
    assert end is not None
    up = np.array([0.0, 0.0, 1.0])
    tilt_deg = math.degrees(math.acos(np.clip((end.internal_T_cam.R.T @ up) @ (cams[-1].R.T @ up), -1.0, 1.0)))
    assert tilt_deg < 0.1
    # 3 deg over 0.75 m would be 4 cm; from the state's tilt the end is where the body flew
    assert np.linalg.norm(end.internal_T_cam.t - cams[-1].t) < 0.01
    # the heading is the frame's: a 2 deg heading error stays 2 deg
    turned = Transform(rot_z(math.radians(2.0)) @ cams[0].R, cams[0].t)
    motion.track(0, turned, np.diag([1e-6] * 6), 0, states[0])
    end = motion.coast((len(body) - 1) * dt_ns, states[-1])
    assert end is not None
    fwd_est, fwd_true = end.internal_T_cam.R[:, 2], cams[-1].R[:, 2]
    yaw_err = math.degrees(math.atan2(fwd_est[1], fwd_est[0]) - math.atan2(fwd_true[1], fwd_true[0]))
    assert abs(yaw_err - 2.0) < 0.1
