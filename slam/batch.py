"""The batch: Levenberg-Marquardt over EVERY located frame and every mapped marker, from the
incremental solution. Pure.

Each frame the online estimator located is a node with the corners of the markers it used, as they now
are (a use of an earlier, re-initialised generation, and a detection not used online because the marker
was not mapped yet, count once they fit the final map, seen from the frame located again in it). The
velocity links each pair of frames the online filter fused (``BetweenFactorPose3``; one it gated out as
contradicting the corners is not trusted here either; across a gap, the dead reckoning that bridged
it); the state's attitude and height factors go on the
online keyframes only, as online: consecutive readings share the whole-degree rounding and the IMU's
bias, and 30 a second counted as independent would outweigh the corners.

Frames: everything stays in the estimator's ``internal`` frame; the caller re-expresses it in ``world``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from slam import factors
from slam.graph import MarkerGraph
from slam.heading import HeadingFrames
from slam.localise import Localiser, internal_corners
from slam.motion import MotionFilter
from slam.projection import marker_rms_px, up_in_cam
from slam.types import FrameDetections, MarkerDetection
from tellonav.geometry import Transform
from tellonav.markers import marker_corners
from tellonav.messages import TelloState


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """One frame as the estimator saw it and what it made of it, kept for the batch: its detections and
    state, its ``internal_T_cam`` (None: not located), the keyframe it became, the frame whose pose the
    velocity predicted it from (when they agreed) with that motion (``cam0_T_cam1`` and its covariance,
    which the batch links the two by), and the key generation of each marker it used."""

    detections: FrameDetections
    state: TelloState | None
    internal_T_cam: Transform | None = None
    keyframe_index: int | None = None
    motion_from: int | None = None
    used_gens: dict[int, int] = field(default_factory=dict)
    motion_delta: tuple[Transform, np.ndarray] | None = None
    # a keyframe dead-reckoned across a gap: its pose's covariance then, which holds it (as online) where
    # the batch cannot link it to the frame before the gap (that frame not kept, or the velocity dropped)
    prior_covariance: np.ndarray | None = None

    @property
    def used_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self.used_gens))


@dataclass(frozen=True, eq=False)
class BatchSolution:
    """The batch's markers (``internal_T_marker`` and 6x6 covariance, NaN when not computed) and its
    frames (the record, ``internal_T_cam`` and covariance), in input order."""

    markers: dict[int, tuple[Transform, np.ndarray]]
    frames: list[tuple[FrameRecord, Transform, np.ndarray]]


def batch_optimize(
    graph: MarkerGraph,
    frames: Sequence[FrameRecord],
    localiser: Localiser,
    motion: MotionFilter,
    sigma_px: float,
    max_iterations: int = 100,
    covariances: bool = True,
    frame_covariances: bool = True,
) -> BatchSolution:
    """Solve the batch from ``graph``'s current markers and the located ``frames``; see the module."""
    markers = graph.estimates()
    chosen: list[tuple[int, FrameRecord, list[MarkerDetection]]] = []
    for n, rec in enumerate(frames):
        if rec.internal_T_cam is None:
            continue
        current = {i for i, g in rec.used_gens.items() if graph.generation(i) == g and i in graph.in_graph}
        maybe = [d for d in rec.detections.detections if d.marker_id in graph.in_graph - current]
        obs = [d for d in rec.detections.detections if d.marker_id in current]
        if maybe:
            obs += [d for d in maybe if _consistent(localiser, markers, sigma_px, rec, d, current)]
        if obs:
            chosen.append((n, rec, obs))
    nodes = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    # a marker no kept frame observes would be undetermined: it stays out of the batch map
    seen = {d.marker_id for _, _, obs in chosen for d in obs}
    for i in sorted(seen | ({graph.anchor_id} & graph.in_graph)):
        graph.add_marker(nodes, values, i, graph.sizes[i], markers[i])
    in_batch: set[int] = set()
    heading = HeadingFrames(graph.config, graph.camera.body_T_cam, history=None)
    for rec in frames:  # every state first: a keyframe's attitude is interpolated to its frame's stamp
        heading.observe(rec.state)
    for n, rec, obs in chosen:
        key = factors.frame_key(n)
        assert rec.internal_T_cam is not None  # chosen frames are located
        values.insert(key, factors.to_pose3(rec.internal_T_cam))
        graph.add_observations(nodes, key, obs, sigma_px)
        if motion.velocity_trusted and rec.motion_from in in_batch and rec.motion_delta is not None:
            delta, q = rec.motion_delta
            nodes.add(factors.motion_factor(factors.frame_key(rec.motion_from), key, delta, q))
        elif rec.prior_covariance is not None:
            noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(rec.prior_covariance, dtype=np.float64))
            nodes.add(gtsam.PriorFactorPose3(key, factors.to_pose3(rec.internal_T_cam), noise))
        in_batch.add(n)
        if rec.keyframe_index is not None:
            graph.add_state(nodes, key, rec.state)
            heading.add(nodes, values, key, rec.detections.stamp_ns, rec.state, rec.internal_T_cam)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    result = gtsam.LevenbergMarquardtOptimizer(nodes, values, params).optimize()
    marginals = gtsam.Marginals(nodes, result) if covariances else None
    nan = np.full((6, 6), np.nan)
    solved: dict[int, tuple[Transform, np.ndarray]] = {}
    for i in sorted(graph.in_graph & seen):
        key = graph.marker_key(i)
        marker_T_internal = factors.from_pose3(result.atPose3(key))
        cov = (
            nan
            if marginals is None
            else factors.marker_covariance_from_inverse(marker_T_internal, marginals.marginalCovariance(key))
        )
        solved[i] = (marker_T_internal.inverse(), cov)
    poses = []
    for n, rec, _ in chosen:
        key = factors.frame_key(n)
        cov = np.asarray(marginals.marginalCovariance(key)) if marginals is not None and frame_covariances else nan
        poses.append((rec, factors.from_pose3(result.atPose3(key)), cov))
    return BatchSolution(solved, poses)


def _consistent(
    localiser: Localiser,
    markers: dict[int, Transform],
    sigma_px: float,
    rec: FrameRecord,
    d: MarkerDetection,
    current: set[int],
) -> bool:
    """Whether a detection fits the final map, seen from the frame located again in the final map by
    the markers it used that are still current (the map has moved since the frame was seen, by a
    loop closure say, so the frame's online pose alone would misjudge it)."""
    assert rec.internal_T_cam is not None
    internal_T_cam = rec.internal_T_cam
    others = [x for x in rec.detections.detections if x.marker_id in current and x.marker_id != d.marker_id]
    if others:
        points, corners_px = internal_corners(markers, others)
        state = rec.state
        up_cam = None if state is None else up_in_cam(state.roll_rad, state.pitch_rad, localiser.camera.body_T_cam)
        internal_T_cam, _ = localiser.refine(internal_T_cam, points, corners_px, up_cam, sigma_px)
    points = markers[d.marker_id].apply(marker_corners(d.size_m))
    rms = marker_rms_px(localiser.camera, internal_T_cam.inverse(), points, d.corners_px)
    return rms <= localiser.config.max_reprojection_px
