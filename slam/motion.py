"""The motion model: the Tello state's velocity predicts each frame from the last one. Pure numpy.

Each frame is first located on its own (the map, keyframes and new markers are built from that pose: a
filtered pose lags the motion and would put the lag into the map); then ``MotionFilter.fuse`` combines it
with the prediction from the last located frame in one information-form Kalman update, which averages
the per-frame corner noise over ~10 frames. A frame whose innovation exceeds ``motion_gate_chi2`` (a jump,
a map update that moved it, a wrong velocity) is not fused and the filter restarts from it; if most
predictions are turned down over ``velocity_check_frames``, the velocity is dropped for the flight
(``velocity_trusted``). The batch links the frames the filter fused with the same ``velocity_delta``.

Across a gap (no located frame for longer than ``recent_ns``: the corner of a floor loop, where the last
marker of one side has passed below the view before the next side's first is in it) the filter
**coasts**: ``coast`` dead-reckons from the last located frame with the state's absolute attitude (the
rotation since then; whole degrees, but not a random walk) and its velocity integrated in that frame,
with a translation sigma that grows with the gap (``velocity_sigma_mps`` times its length: a velocity's
error, rounding or optical-flow bias, lasts, it does not average out). Up to ``coast_max_ns`` that is
the prediction the next located frame is fused with and the batch links it by, and the pose from which
markers first seen after the gap are mapped (loosely; the batch tightens them).

Poses are ``internal_T_cam`` (the estimator's graph frame); covariances 6x6, rotation then translation,
right perturbation.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from slam.config import EstimatorConfig
from slam.projection import UP
from tellonav.geometry import Transform, adjoint, so3_exp, so3_log
from tellonav.messages import TelloState


def velocity_delta(
    velocity_body_mps: tuple[float, float, float],
    dt_s: float,
    body_T_cam: Transform,
    velocity_sigma_mps: float,
    rotation_rate_sigma_radps: float,
) -> tuple[Transform, np.ndarray]:
    """``cam0_T_cam1`` over ``dt_s`` from the body velocity the state reports, and its 6x6 covariance
    (rotation then translation, in cam0).

    The translation is the body velocity (FLU, m/s) rotated into the camera and integrated over ``dt_s``;
    the rotation is predicted as none, with ``rotation_rate_sigma_radps * dt_s`` per axis (the state has
    no gyro rates, and its whole-degree yaw at 10 Hz is coarser than that). Both are the BODY's: the
    covariance is carried to the camera through the mount's adjoint, so that the camera's lever arm
    (4 cm ahead of the body's centre on a Tello: 4-6 cm/s sideways in a 1-1.5 rad/s turn, more than the
    velocity's sigma) moves the camera as the rotation the corners show implies, instead of being a
    translation error of one sign in every factor of a turn (the robustness matrix's walls: batch
    4.4 cm without it, 0.5 cm with the lever arm accounted for)."""
    v_cam = body_T_cam.R.T @ np.asarray(velocity_body_mps, dtype=np.float64)
    sr = rotation_rate_sigma_radps * dt_s
    st = velocity_sigma_mps * dt_s
    cov_body = np.diag([sr * sr] * 3 + [st * st] * 3)
    # body0_T_body1 = (I, v dt) seen from the camera: cam0_T_cam1 = cam_T_body body0_T_body1 body_T_cam,
    # whose mean translation is v_cam dt and whose right perturbation is Ad(cam_T_body) of the body's
    ad = adjoint(body_T_cam.inverse())
    return Transform(np.eye(3), v_cam * dt_s), ad @ cov_body @ ad.T


def pose_residual(pose: Transform, predicted: Transform) -> np.ndarray:
    """``Log(predicted^-1 pose)`` to first order, rotation then translation (in the predicted frame)."""
    return np.concatenate([so3_log(predicted.R.T @ pose.R), predicted.R.T @ (pose.t - predicted.t)])


def attitude_delta(
    world_R_body0: np.ndarray, world_R_body1: np.ndarray, sigma0_rad: float, sigma1_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """``body0_R_body1`` from two absolute attitudes (the state's roll, pitch and yaw) and its 3x3
    covariance (rad^2): each reading's error, not the gap's length (the attitude does not random-walk)."""
    return world_R_body0.T @ world_R_body1, np.eye(3) * (sigma0_rad**2 + sigma1_rad**2)


def world_R_body(state: TelloState) -> np.ndarray:
    """The body's attitude as the state gives it (forward-left-up; yaw from the take-off heading)."""
    return Transform.from_rpy(state.roll_rad, state.pitch_rad, state.yaw_rad).R


@dataclass(frozen=True, eq=False)
class Track:
    """The last located frame: what the next frame is predicted from."""

    stamp_ns: int
    internal_T_cam: Transform
    covariance: np.ndarray  # 6x6, right perturbation
    frame_index: int


@dataclass(frozen=True, eq=False)
class Prediction:
    """A frame's ``internal_T_cam`` as the velocity predicts it from frame ``from_frame``, with its
    covariance; ``delta`` is the motion from there (``cam0_T_cam1`` and its 6x6 covariance), which the
    batch links the two frames by; ``coasted``: dead-reckoned across a gap (see the module)."""

    internal_T_cam: Transform
    covariance: np.ndarray
    from_frame: int
    delta: tuple[Transform, np.ndarray]
    coasted: bool = False


@dataclass(frozen=True, eq=False)
class _Coast:
    """Dead reckoning since the track ``origin``: the attitude there (and its sigma, rad), the body's
    travel since (in the origin's body frame, m) and the stamp it has been integrated up to."""

    origin: Track
    world_R_body0: np.ndarray
    sigma0_rad: float
    body0_t_body: np.ndarray
    stamp_ns: int


@dataclass(frozen=True, eq=False)
class Fused:
    """A frame's output pose: its own, or fused with the prediction from frame ``motion_from`` (then
    ``motion_delta`` is the prediction's motion, ``cam0_T_cam1`` and its covariance)."""

    internal_T_cam: Transform
    covariance: np.ndarray
    motion_from: int | None
    motion_delta: tuple[Transform, np.ndarray] | None = None


def carry_attitude(state0: TelloState, state1: TelloState, stamp_ns: int, sigma_rad: float) -> tuple[np.ndarray, float]:
    """``world_R_body`` at ``stamp_ns`` from two states (``state0`` the earlier) and its sigma per axis
    (rad): between them, interpolated at their rate; after ``state1`` (up to 0.5 s), carried on at it,
    with half the carried angle added to the reading's ``sigma_rad`` (a turn's rate changes, it ends).
    Otherwise the nearer state's attitude as it is."""
    world_R_body1 = world_R_body(state1)
    dt_s = (state1.stamp_ns - state0.stamp_ns) * 1e-9
    ahead_s = (stamp_ns - state1.stamp_ns) * 1e-9
    if not 0 < dt_s <= 0.5 or not -dt_s <= ahead_s <= 0.5:
        near = state1 if abs(ahead_s) <= abs(ahead_s + dt_s) else state0
        return world_R_body(near), sigma_rad
    rate = so3_log(world_R_body(state0).T @ world_R_body1) / dt_s  # body rates, rad/s
    turn = rate * ahead_s
    if ahead_s <= 0:  # between the two: both readings bound it
        return world_R_body1 @ so3_exp(turn), sigma_rad
    return world_R_body1 @ so3_exp(turn), math.hypot(sigma_rad, 0.5 * float(np.linalg.norm(turn)))


def levelled(internal_T_cam: Transform, up_cam: np.ndarray) -> Transform:
    """``internal_T_cam`` turned (about its own centre, by the smallest rotation) so that the graph's up
    (internal z) seen from the camera is ``up_cam``: the state's gravity, which is good to about half a
    degree, in place of the tilt the corners gave; the heading is kept."""
    u_est = internal_T_cam.R.T @ UP
    u = np.asarray(up_cam, dtype=np.float64) / np.linalg.norm(up_cam)
    axis = np.cross(u, u_est)
    s, c = float(np.linalg.norm(axis)), float(np.dot(u, u_est))
    if s < 1e-12:
        return internal_T_cam
    turn = so3_exp(axis / s * math.atan2(s, c))  # cam_R_cam': takes u to u_est
    return Transform(internal_T_cam.R @ turn, internal_T_cam.t)


class MotionFilter:
    """The last located frame, the velocity prediction from it, the fusion and the velocity's self-check."""

    def __init__(self, config: EstimatorConfig, body_T_cam: Transform) -> None:
        self.config = config
        self.body_T_cam = body_T_cam
        self.last: Track | None = None
        self._fused_recent: deque[bool] = deque(maxlen=max(1, config.velocity_check_frames))
        self._velocity_trusted = True
        self._coast: _Coast | None = None
        self._states: deque[TelloState] = deque(maxlen=2)  # the last two states, for the attitude's rate

    @property
    def velocity_trusted(self) -> bool:
        """False once the state's velocity has disagreed with the camera too often (it is then unused)."""
        return self._velocity_trusted

    def observe(self, state: TelloState | None) -> None:
        """A state as it comes (each is given with every frame until the next): the last two give the
        rate at which ``attitude_at`` carries the attitude to a frame's stamp."""
        if state is not None and (not self._states or state.stamp_ns > self._states[-1].stamp_ns):
            self._states.append(state)

    def attitude_at(self, stamp_ns: int, state: TelloState) -> tuple[np.ndarray, float]:
        """``world_R_body`` at ``stamp_ns`` and its sigma per axis (rad): the state's attitude carried
        forward at the rate of the last two states (``carry_attitude``). The state comes at 10 Hz, so a
        frame's is up to 100 ms old, and at the end of a turn (65 deg/s on the robustness matrix's floor
        loops) that is 4 deg, which a dead-reckoned keyframe would give every marker mapped from it."""
        states = self._states
        if len(states) < 2 or states[-1].stamp_ns != state.stamp_ns:
            return world_R_body(state), self.config.attitude_sigma_rad
        return carry_attitude(states[0], states[1], stamp_ns, self.config.attitude_sigma_rad)

    def track(
        self,
        stamp_ns: int,
        internal_T_cam: Transform,
        covariance: np.ndarray,
        frame_index: int,
        state: TelloState | None = None,
    ) -> None:
        """Frame ``frame_index`` was located: the next frame is predicted from it (and a gap after it
        coasted from it, given the ``state`` it came with)."""
        self.last = Track(stamp_ns, internal_T_cam, covariance, frame_index)
        if state is None:
            self._coast = None
            return
        world_R_body0, sigma0 = self.attitude_at(stamp_ns, state)
        # the dead reckoning starts from the state's tilt: the corners of a frame whose last marker is
        # leaving the view can put its tilt 2-4 deg off, which over a metre and a half flown blind is
        # 5-10 cm of height
        up_cam = self.body_T_cam.R.T @ (world_R_body0.T @ UP)
        start = Track(stamp_ns, levelled(internal_T_cam, up_cam), covariance, frame_index)
        self._coast = _Coast(start, world_R_body0, sigma0, np.zeros(3), stamp_ns)

    def coast(self, stamp_ns: int, state: TelloState | None) -> Prediction | None:
        """Dead reckoning from the last located frame to ``stamp_ns`` (see the module): every frame after
        that one goes through here, so the velocity is integrated at the frame rate. The prediction,
        or None without a state, a trusted velocity, a finite covariance, or past ``coast_max_ns``."""
        c = self._coast
        cfg = self.config
        if c is None or state is None or not (cfg.use_velocity and self._velocity_trusted):
            return None
        if stamp_ns < c.stamp_ns:  # older than what is integrated already: nothing to add
            return None
        if stamp_ns - c.origin.stamp_ns > cfg.coast_max_ns:  # the gap is too long: it ends for good
            self._coast = None
            return None
        world_R_body1, sigma1 = self.attitude_at(stamp_ns, state)
        body0_R_body1, cov_r = attitude_delta(c.world_R_body0, world_R_body1, c.sigma0_rad, sigma1)
        travel = c.body0_t_body + body0_R_body1 @ np.asarray(state.velocity_mps) * ((stamp_ns - c.stamp_ns) * 1e-9)
        self._coast = c = _Coast(c.origin, c.world_R_body0, c.sigma0_rad, travel, stamp_ns)
        gap_s = (stamp_ns - c.origin.stamp_ns) * 1e-9
        if gap_s <= 0 or not np.all(np.isfinite(c.origin.covariance)):
            return None
        # the body's motion (right perturbation in body1), carried to the camera through the mount
        st = cfg.velocity_sigma_mps * gap_s
        cov_body = np.zeros((6, 6))
        cov_body[:3, :3] = cov_r
        cov_body[3:, 3:] = body0_R_body1.T @ (np.eye(3) * st * st) @ body0_R_body1
        body_T_cam = self.body_T_cam
        delta = body_T_cam.inverse() * Transform(body0_R_body1, travel) * body_T_cam
        ad = adjoint(body_T_cam.inverse())
        q = ad @ cov_body @ ad.T
        adj = adjoint(delta.inverse())
        cov = adj @ c.origin.covariance @ adj.T + q
        pose = c.origin.internal_T_cam * delta
        return Prediction(pose, 0.5 * (cov + cov.T), c.origin.frame_index, (delta, 0.5 * (q + q.T)), coasted=True)

    def recent(self, stamp_ns: int) -> Track | None:
        """The last located frame if it is at most ``recent_ns`` old (it then predicts this one)."""
        last = self.last
        return last if last is not None and 0 <= stamp_ns - last.stamp_ns <= self.config.recent_ns else None

    def delta(self, state: TelloState, dt_ns: int) -> tuple[Transform, np.ndarray]:
        """``cam0_T_cam1`` over ``dt_ns`` from the state's velocity, and its 6x6 covariance."""
        cfg = self.config
        return velocity_delta(
            state.velocity_mps, dt_ns * 1e-9, self.body_T_cam, cfg.velocity_sigma_mps, cfg.rotation_rate_sigma_radps
        )

    def predict(self, stamp_ns: int, state: TelloState | None) -> Prediction | None:
        """The velocity prediction of this frame from the last pose; None without velocity, a recent
        pose or a finite covariance."""
        recent = self.recent(stamp_ns)
        if not (self.config.use_velocity and self._velocity_trusted) or state is None or recent is None:
            return None
        dt_ns = stamp_ns - recent.stamp_ns
        if dt_ns == 0 or not np.all(np.isfinite(recent.covariance)):
            return None
        delta, q = self.delta(state, dt_ns)
        adj = adjoint(delta.inverse())
        cov = adj @ recent.covariance @ adj.T + q
        return Prediction(recent.internal_T_cam * delta, 0.5 * (cov + cov.T), recent.frame_index, (delta, q))

    def fuse(self, internal_T_cam: Transform, covariance: np.ndarray, prediction: Prediction | None) -> Fused:
        """The frame's own pose (``internal_T_cam`` from its own evidence, with its ``covariance``) fused
        with the prediction: one information-form Kalman update linearised at the frame's pose (right
        perturbation). A frame whose innovation exceeds ``motion_gate_chi2`` (a jump the velocity did not
        foresee, a map update that moved it, a velocity that is wrong) is returned as it is, and the
        filter restarts from it. Every prediction counts for the velocity's check."""
        fused = self._fuse(internal_T_cam, covariance, prediction)
        if prediction is not None:
            self._judge(fused.motion_from is not None)
        return fused

    def peek(self, internal_T_cam: Transform, covariance: np.ndarray, prediction: Prediction | None) -> Fused:
        """``fuse`` without counting the prediction for the velocity's check: the pose a frame is
        published with before its map update, which then settles it with ``fuse``."""
        return self._fuse(internal_T_cam, covariance, prediction)

    def _fuse(self, internal_T_cam: Transform, covariance: np.ndarray, prediction: Prediction | None) -> Fused:
        if prediction is None or not np.all(np.isfinite(covariance)):
            return Fused(internal_T_cam, covariance, None)
        predicted, cov_p = prediction.internal_T_cam, prediction.covariance
        e0 = pose_residual(internal_T_cam, predicted)
        jac = np.eye(6)
        jac[3:, 3:] = predicted.R.T @ internal_T_cam.R
        innovation_cov = jac @ covariance @ jac.T + cov_p
        if float(e0 @ np.linalg.solve(innovation_cov, e0)) > self.config.motion_gate_chi2:
            return Fused(internal_T_cam, covariance, None)
        info_p = np.linalg.inv(cov_p)
        info = np.linalg.inv(covariance) + jac.T @ info_p @ jac
        cov = np.linalg.inv(info)
        xi = -cov @ (jac.T @ info_p @ e0)
        pose = Transform(internal_T_cam.R @ so3_exp(xi[:3]), internal_T_cam.t + internal_T_cam.R @ xi[3:])
        return Fused(pose, 0.5 * (cov + cov.T), prediction.from_frame, prediction.delta)

    def _judge(self, fused: bool) -> None:
        q = self._fused_recent
        q.append(fused)
        if len(q) == q.maxlen and sum(q) < 0.5 * len(q):
            self._velocity_trusted = False
