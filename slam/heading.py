"""The Tello's yaw as a heading reference for the keyframes: the factors that stop the map's heading from
drifting where the markers alone cannot hold it (a corridor, a hand-off from one marker to the next). Pure.

The state's attitude gives ``imu_R_body``: roll and pitch against gravity (``attitude_factor``), and a
yaw from the take-off heading that drifts slowly. Its frame ``imu`` is unknown in the graph's internal
frame but for one yaw, so each heading window (``heading_window_ns``) gets a node ``internal_T_imu``
(``heading_key(j)``; only its rotation about up means anything) and each keyframe with a state a factor
between it and its camera: ``imu_R_cam = imu_R_body * body_R_cam``, held about up by the reading's sigma
(``attitude_sigma_rad``) plus the drift since the window began, free about the other two axes (the
gravity factor holds those) and in translation. Consecutive windows are linked by the drift over the
time between them (``heading_drift_radps``). On the thesis's two real flights the Tello's yaw drifted
from the motion capture's by 1.2 and 2.5 deg/min, and scattered 0.3-0.5 deg about that line.

Frames: ``internal`` is the graph's (z up: the attitude factor's nav frame), ``imu`` the state's.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from slam import factors
from slam.config import EstimatorConfig
from slam.motion import carry_attitude, world_R_body
from slam.projection import UP
from tellonav.geometry import Transform
from tellonav.messages import TelloState

_FREE = 1e-6  # information (1/sigma^2) along the axes a heading factor leaves free
_TILT_SIGMA_RAD = 0.01  # a heading node's roll and pitch: the imu frame is level, as the graph's is
_POSITION_SIGMA_M = 1.0  # a heading node's translation means nothing: held loosely at the origin


def _yaw_only(rot: np.ndarray) -> np.ndarray:
    """The rotation about z closest in heading to ``rot`` (its x axis's azimuth)."""
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    return Transform.from_rpy(0.0, 0.0, yaw).R


def heading_noise(up_cam: np.ndarray, sigma_rad: float, huber_k: float) -> gtsam.noiseModel.Base:
    """A ``BetweenFactorPose3(internal_T_imu, internal_T_cam)``'s noise: the rotation error (in cam)
    about ``up_cam`` (world up in the camera) has ``sigma_rad``; the other axes and the translation free.
    Huber past ``huber_k`` sigmas (<= 0: none), so that a yaw reading that jumps cannot turn the map."""
    u = np.asarray(up_cam, dtype=np.float64)
    u = u / np.linalg.norm(u)
    info = np.eye(6) * _FREE
    info[:3, :3] += np.outer(u, u) * (1.0 / sigma_rad**2 - _FREE)
    gaussian = gtsam.noiseModel.Gaussian.Information(info)
    if huber_k <= 0:
        return gaussian
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), gaussian)


@dataclass(frozen=True)
class _Window:
    index: int
    start_ns: int


class HeadingFrames:
    """The heading nodes of one graph (the online iSAM2 graph, or one batch): ``add`` puts a keyframe's
    heading factor into the graph and values it is given, with a new node when its window starts."""

    def __init__(self, config: EstimatorConfig, body_T_cam: Transform, history: int | None = 64) -> None:
        self.config = config
        self.body_T_cam = body_T_cam
        self._window: _Window | None = None
        self._states: deque[TelloState] = deque(maxlen=history)  # the states seen, oldest first

    def observe(self, state: TelloState | None) -> None:
        """A state as it comes (each may come again with every frame until the next): the attitude at a
        keyframe's stamp is interpolated between the states either side of it, or carried on from the
        last two (``carry_attitude``): a state is up to 100 ms older than its frame, 6 deg in a turn."""
        if state is not None and (not self._states or state.stamp_ns > self._states[-1].stamp_ns):
            self._states.append(state)

    def _attitude(self, stamp_ns: int, state: TelloState) -> tuple[np.ndarray, float]:
        sigma = self.config.attitude_sigma_rad
        states = self._states
        later = bisect.bisect_right(states, stamp_ns, key=lambda s: s.stamp_ns)  # the first state after it
        # the two either side of it, or the last two before it
        i1 = min(later, len(states) - 1)
        if i1 >= 1:
            return carry_attitude(states[i1 - 1], states[i1], stamp_ns, sigma)
        return world_R_body(state), sigma

    def add(
        self,
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        cam_key: int,
        stamp_ns: int,
        state: TelloState | None,
        internal_T_cam: Transform,
    ) -> None:
        """Keyframe ``cam_key`` (at ``internal_T_cam``, its current estimate; its frame at ``stamp_ns``)
        came with ``state``: its heading factor, and (the first keyframe of a window) the window's node,
        its initial value from this keyframe, and its link to the window before. Nothing without a state
        or with ``use_heading`` off."""
        cfg = self.config
        if state is None or not cfg.use_heading:
            return
        self.observe(state)
        imu_R_body, sigma_read = self._attitude(stamp_ns, state)
        imu_R_cam = imu_R_body @ self.body_T_cam.R
        w = self._window
        # a window begins with the first keyframe past the last's span; a late keyframe (an earlier
        # frame that now maps a marker) goes into the current window, with the drift to its stamp
        if w is None or stamp_ns - w.start_ns >= cfg.heading_window_ns:
            j = 0 if w is None else w.index + 1
            key = factors.heading_key(j)
            internal_T_imu = factors.to_pose3(Transform(_yaw_only(internal_T_cam.R @ imu_R_cam.T), np.zeros(3)))
            values.insert(key, internal_T_imu)
            if w is None:  # the first: only its tilt and position held, its yaw is the markers'
                sig = np.array([_TILT_SIGMA_RAD, _TILT_SIGMA_RAD, 1e3] + [_POSITION_SIGMA_M] * 3)
                graph.add(gtsam.PriorFactorPose3(key, internal_T_imu, gtsam.noiseModel.Diagonal.Sigmas(sig)))
            else:  # the yaw drifts between windows; tilt and position as tight as the first's
                drift = cfg.heading_drift_radps * max(stamp_ns - w.start_ns, 0) * 1e-9
                sig = np.array([_TILT_SIGMA_RAD, _TILT_SIGMA_RAD, max(drift, 1e-6)] + [_POSITION_SIGMA_M] * 3)
                graph.add(
                    gtsam.BetweenFactorPose3(
                        factors.heading_key(w.index), key, gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig)
                    )
                )
            w = self._window = _Window(j, stamp_ns)
        since_s = abs(stamp_ns - w.start_ns) * 1e-9
        sigma = math.hypot(sigma_read, cfg.heading_drift_radps * since_s)
        up_cam = imu_R_cam.T @ UP
        graph.add(
            gtsam.BetweenFactorPose3(
                factors.heading_key(w.index),
                cam_key,
                factors.to_pose3(Transform(imu_R_cam, np.zeros(3))),
                heading_noise(up_cam, sigma, cfg.huber_k),
            )
        )
