"""The marker map and its iSAM2 graph: keyframes, markers and their factors, flip re-initialisation.

Nodes are KEYFRAMES only (``factors``: every marker corner a C++ projection factor with a Huber kernel in
units of the corner sigma, so one bad corner does not down-weight the other three). A frame becomes one
when a new marker is added, or when the camera is farther than ``keyframe_translation_m`` / turned more
than ``keyframe_rotation_deg`` from every keyframe that saw all of the markers now in view: hovering adds
nothing, so the graph (and the update cost) grows with the explored space, not with flight time.
Keyframes carry the state's factors: ``AttitudeFactorPose3`` (gravity from roll/pitch) and optionally a
ToF height; with ``floor`` every marker but the anchor lies on the floor plane.

After the fact: a marker whose corners a new keyframe reprojects worse than ``max_reprojection_px``
while another marker fits (``keyframe_outliers``), or a mapped marker that PnP leaves out
``suspect_frames`` frames in a row (``suspects``), is taken for a flip that got in: ``reinitialise``
removes its corner factors (its old variables stay, held by a weak prior), and it gets a new key
generation to re-enter through confirmation.

Frames: the graph is built in the estimator's ``internal`` frame (a prior map's world, or the anchor
marker's frame with the mount); ``markers`` holds each marker's ``internal_T_marker`` as localisation
sees it: the anchor and a prior map's markers from the start, graph markers as their keyframes leave them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from slam import factors
from slam.config import EstimatorConfig
from slam.heading import HeadingFrames
from slam.projection import marker_rms_px, up_in_cam
from slam.types import MarkerDetection
from tellonav.camera import CameraModel
from tellonav.geometry import Transform
from tellonav.markers import marker_corners
from tellonav.messages import TelloState

_SETTLE_STEPS = 3  # extra iSAM2 steps a keyframe gets before a misfitting marker is taken for a flip


@dataclass(frozen=True, eq=False)
class Keyframe:
    """Where a keyframe's camera is (internal frame, m), its optical axis (cam z) and the markers it saw."""

    position: np.ndarray
    axis: np.ndarray
    ids: frozenset[int]


class MarkerGraph:
    """The map: ``markers`` and ``sizes`` for localisation, the iSAM2 graph behind them, and the recipe
    (``add_marker``, ``add_observations``, ``add_state``) that the batch builds its own graph with."""

    def __init__(self, camera: CameraModel, config: EstimatorConfig) -> None:
        self.camera = camera
        self.config = config
        self._graph_camera = factors.GraphCamera(camera)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(config.relinearize_threshold)
        params.relinearizeSkip = config.relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self.anchor_id: int | None = None
        self.markers: dict[int, Transform] = {}  # internal_T_marker
        self.sizes: dict[int, float] = {}
        self.in_graph: set[int] = set()
        self.prior_cov: dict[int, np.ndarray] = {}  # a prior map's covariances (world_T_marker, marker frame)
        self.keyframes: list[Keyframe] = []
        self.version = 0  # grows each time the map changes
        self._gen: dict[int, int] = {}  # key generation per marker (grows on re-initialisation)
        self._marker_factors: dict[int, list[int]] = {}  # iSAM2 indices of each marker's corner factors
        self._kf_of_marker: dict[int, list[int]] = {}
        self._bad_streak: dict[int, int] = {}
        self._noise_sigma_px = math.nan
        self._noise: gtsam.noiseModel.Base | None = None
        self.heading = HeadingFrames(config, camera.body_T_cam)  # the keyframes' yaw reference nodes
        if config.prior_map is not None:
            for m in config.prior_map.markers:
                self.markers[m.marker_id] = m.world_T_marker
                self.sizes[m.marker_id] = m.size_m
                self.prior_cov[m.marker_id] = np.asarray(m.covariance, dtype=np.float64)

    # --- reading -----------------------------------------------------------------------------------
    def anchor(self, marker_id: int, size_m: float, internal_T_marker: Transform) -> None:
        """The marker whose frame (with the mount) the graph is built in."""
        self.anchor_id = marker_id
        self.markers[marker_id] = internal_T_marker
        self.sizes[marker_id] = size_m

    def generation(self, marker_id: int) -> int:
        return self._gen.get(marker_id, 0)

    def marker_key(self, marker_id: int) -> int:
        return factors.marker_key(marker_id, self.generation(marker_id))

    def estimate(self, marker_id: int) -> Transform:
        """A graph marker's ``internal_T_marker`` as iSAM2 now has it."""
        return factors.from_pose3(self._isam.calculateEstimatePose3(self.marker_key(marker_id))).inverse()

    def estimates(self) -> dict[int, Transform]:
        """Every graph marker's ``internal_T_marker`` as iSAM2 now has it."""
        return {i: self.estimate(i) for i in self.in_graph}

    def covariance(self, marker_id: int) -> np.ndarray:
        """A graph marker's 6x6 marginal covariance (right perturbation, marker frame)."""
        key = self.marker_key(marker_id)
        marker_T_internal = factors.from_pose3(self._isam.calculateEstimatePose3(key))
        return factors.marker_covariance_from_inverse(marker_T_internal, np.asarray(self._isam.marginalCovariance(key)))

    def floor_z_m(self) -> float:
        """The floor's z in the internal frame. The anchor is a floor marker when ``floor`` is set: in its
        frame the floor is z = 0, unless it is the origin itself or a prior map fixes the world, where the
        world's ``floor_z_m`` holds."""
        if self.config.prior_map is not None or self.anchor_id == self.config.origin_id:
            return self.config.floor_z_m
        return 0.0

    def needs_keyframe(self, internal_T_cam: Transform, ids: set[int]) -> bool:
        """Whether a frame seeing ``ids`` from here is unlike every keyframe that saw them all."""
        if not ids:
            return False
        pos = internal_T_cam.t
        axis = internal_T_cam.R[:, 2]
        cos_thr = math.cos(math.radians(self.config.keyframe_rotation_deg))
        first = min(ids, key=lambda i: len(self._kf_of_marker.get(i, ())))
        for k in self._kf_of_marker.get(first, ()):
            kf = self.keyframes[k]
            if (
                np.linalg.norm(kf.position - pos) <= self.config.keyframe_translation_m
                and float(kf.axis @ axis) >= cos_thr
                and ids <= kf.ids
            ):
                return False
        return True

    # --- the recipe --------------------------------------------------------------------------------
    def add_marker(
        self,
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        marker_id: int,
        size_m: float,
        internal_T_marker: Transform,
    ) -> None:
        """A marker's variables and what holds it: a prior map's covariance, the anchor's tight prior, the floor."""
        cfg = self.config
        gen = self.generation(marker_id)
        key = factors.marker_key(marker_id, gen)
        factors.add_marker_variables(graph, values, marker_id, size_m, internal_T_marker, gen)
        if cfg.prior_map is not None and marker_id in self.prior_cov:
            cov = factors.marker_inverse_covariance(internal_T_marker, self.prior_cov[marker_id]) + 1e-10 * np.eye(6)
            graph.add(factors.marker_prior(key, internal_T_marker, gtsam.noiseModel.Gaussian.Covariance(cov)))
        elif marker_id == self.anchor_id:
            graph.add(
                factors.marker_prior(key, internal_T_marker, gtsam.noiseModel.Isotropic.Sigma(6, cfg.anchor_sigma))
            )
        if cfg.floor and marker_id != self.anchor_id:
            factors.floor_factors(graph, marker_id, self.floor_z_m(), cfg.floor_sigma_rad, cfg.floor_sigma_m, gen)

    def add_observations(
        self, graph: gtsam.NonlinearFactorGraph, key: int, dets: Sequence[MarkerDetection], sigma_px: float
    ) -> list[tuple[int, int, int]]:
        """Corner factors of ``dets`` seen from camera node ``key``; (marker_id, first, end) per marker
        as positions in ``graph``, so the caller can find a marker's factors again."""
        if sigma_px != self._noise_sigma_px:  # one model for every factor of one sigma
            self._noise_sigma_px, self._noise = sigma_px, factors.corner_noise(sigma_px, self.config.huber_k)
        spans = []
        for d in dets:
            n0 = graph.size()
            factors.add_corner_factors(
                graph,
                key,
                d.marker_id,
                self._graph_camera.measurements(d.corners_px),
                self._graph_camera.calibration,
                self._noise,
                self.generation(d.marker_id),
            )
            spans.append((d.marker_id, n0, graph.size()))
        return spans

    def add_state(self, graph: gtsam.NonlinearFactorGraph, key: int, state: TelloState | None) -> None:
        """The state's factors on camera node ``key``: gravity (roll/pitch) and optionally the ToF height."""
        cfg = self.config
        if state is None:
            return
        body_T_cam = self.camera.body_T_cam
        if cfg.use_attitude:
            graph.add(
                factors.attitude_factor(
                    key, up_in_cam(state.roll_rad, state.pitch_rad, body_T_cam), cfg.attitude_sigma_rad
                )
            )
        if cfg.use_tof and state.tof_m > 0:
            world_R_body = Transform.from_rpy(state.roll_rad, state.pitch_rad, 0.0).R
            body_z = self.floor_z_m() + state.tof_m * float(world_R_body[2, 2])
            cam_z = body_z + float((world_R_body @ body_T_cam.t)[2])
            graph.add(factors.height_factor(key, cam_z, cfg.tof_sigma_m))

    # --- iSAM2 upkeep ------------------------------------------------------------------------------
    def add_keyframe(
        self,
        internal_T_cam: Transform,
        used: Sequence[MarkerDetection],
        new: Sequence[tuple[MarkerDetection, Transform]],
        state: TelloState | None,
        sigma_px: float,
        stamp_ns: int,
        pose_covariance: np.ndarray | None = None,
    ) -> Transform:
        """A keyframe at ``internal_T_cam`` observing ``used`` and the ``new`` markers (detection and
        ``internal_T_marker``), its frame at ``stamp_ns``; returns the keyframe's ``internal_T_cam`` after
        the update.
        ``pose_covariance`` (6x6, right perturbation) puts a prior on the keyframe at ``internal_T_cam``:
        for a keyframe dead-reckoned across a gap, which sees only markers new to the map and would
        otherwise float with them."""
        k = len(self.keyframes)
        key = factors.keyframe_key(k)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        values.insert(key, factors.to_pose3(internal_T_cam))
        if pose_covariance is not None:
            noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(pose_covariance, dtype=np.float64))
            graph.add(gtsam.PriorFactorPose3(key, factors.to_pose3(internal_T_cam), noise))
        for d, internal_T_marker in new:
            self._enter(graph, values, d, internal_T_marker)
        used_ids = {u.marker_id for u in used}
        observed = list(used) + [d for d, _ in new if d.marker_id not in used_ids]
        spans = self.add_observations(graph, key, observed, sigma_px)
        self.add_state(graph, key, state)
        self.heading.add(graph, values, key, stamp_ns, state, internal_T_cam)
        self._update(graph, values, spans)
        internal_T_cam = factors.from_pose3(self._isam.calculateEstimatePose3(key))
        ids = frozenset(d.marker_id for d in observed)
        self._observed_by(k, ids)
        self.keyframes.append(Keyframe(internal_T_cam.t.copy(), internal_T_cam.R[:, 2].copy(), ids))
        return internal_T_cam

    def observe_in_keyframe(self, k: int, d: MarkerDetection, internal_T_marker: Transform, sigma_px: float) -> None:
        """A new marker observed by existing keyframe k (its corners as factors on that keyframe's node)."""
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        self._enter(graph, values, d, internal_T_marker)
        self._update(graph, values, self.add_observations(graph, factors.keyframe_key(k), [d], sigma_px))
        self._observed_by(k, frozenset((d.marker_id,)))
        self.keyframes[k] = replace(self.keyframes[k], ids=self.keyframes[k].ids | {d.marker_id})

    def _enter(
        self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, d: MarkerDetection, internal_T_marker: Transform
    ) -> None:
        """A new marker goes into the graph (its factors go to iSAM2 with the caller's update)."""
        self.add_marker(graph, values, d.marker_id, d.size_m, internal_T_marker)
        self.in_graph.add(d.marker_id)
        self.sizes[d.marker_id] = d.size_m

    def _update(
        self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, spans: Iterable[tuple[int, int, int]]
    ) -> None:
        result = self._isam.update(graph, values)
        indices = list(result.getNewFactorsIndices())
        for i, a, b in spans:
            self._marker_factors.setdefault(i, []).extend(indices[a:b])
        self.version += 1

    def _observed_by(self, k: int, ids: Iterable[int]) -> None:
        # what localisation sees of these markers is what keyframe k leaves them at
        for i in ids:
            self.markers[i] = self.estimate(i)
            self._kf_of_marker.setdefault(i, []).append(k)

    def _may_reinitialise(self, marker_id: int) -> bool:
        # the anchor defines the frame, and a prior map's markers are given
        return marker_id != self.anchor_id and marker_id not in self.prior_cov

    def keyframe_outliers(
        self, k: int, used: Sequence[MarkerDetection], new: Sequence[tuple[MarkerDetection, Transform]]
    ) -> list[int]:
        """After keyframe k's update: the markers whose corners it reprojects worse than
        ``max_reprojection_px`` while another marker fits (flips that got in).

        A keyframe that closes a loop moves the whole loop, and iSAM2's one Gauss-Newton step per update
        leaves that unfinished: the marker where the drift meets the closure still misfits, and taking it
        for a flip cut the loop open again (a floor loop's online map 13 cm off instead of 2). So before
        a marker is judged, iSAM2 gets up to ``_SETTLE_STEPS`` more steps (only when one misfits)."""
        observed = {d.marker_id: d for d in used} | {d.marker_id: d for d, _ in new}
        if len(observed) < 2:
            return []
        thr = self.config.max_reprojection_px
        for step in range(_SETTLE_STEPS + 1):
            rms = self._keyframe_rms_px(k, observed)
            if all(r <= thr for r in rms.values()) or step == _SETTLE_STEPS:
                break
            self._isam.update()
            self._observed_by_again(observed)
        if not any(r <= thr for r in rms.values()):
            return []
        return [i for i, r in rms.items() if r > thr and self._may_reinitialise(i) and i in self.in_graph]

    def _keyframe_rms_px(self, k: int, observed: Mapping[int, MarkerDetection]) -> dict[int, float]:
        """Each observed marker's RMS reprojection (px) from keyframe k, both as iSAM2 now has them."""
        cam_T_internal = factors.from_pose3(self._isam.calculateEstimatePose3(factors.keyframe_key(k))).inverse()
        return {
            i: marker_rms_px(
                self.camera, cam_T_internal, self.estimate(i).apply(marker_corners(d.size_m)), d.corners_px
            )
            for i, d in observed.items()
        }

    def _observed_by_again(self, ids: Iterable[int]) -> None:
        # the keyframe's markers as localisation sees them, after the extra steps
        for i in ids:
            if i in self.in_graph:
                self.markers[i] = self.estimate(i)
        self.version += 1

    def suspects(self, dets: Sequence[MarkerDetection], used_ids: set[int]) -> list[int]:
        """Count the consecutive frames each mapped marker fails reprojection; the ones it has failed
        ``suspect_frames`` times in a row."""
        out = []
        for d in dets:
            i = d.marker_id
            if i not in self.in_graph:
                continue
            if i in used_ids:
                self._bad_streak[i] = 0
                continue
            n = self._bad_streak.get(i, 0) + 1
            self._bad_streak[i] = n
            if n >= self.config.suspect_frames and self._may_reinitialise(i):
                out.append(i)
        return out

    def reinitialise(self, marker_id: int) -> None:
        """Drop a mapped marker's corner factors; it re-enters (new keys) through confirmation."""
        gen = self.generation(marker_id)
        graph = gtsam.NonlinearFactorGraph()
        weak = gtsam.noiseModel.Isotropic.Sigma(6, 1.0)
        # Its old variables and the keyframes that saw it must stay determined once the factors go.
        for key in [factors.marker_key(marker_id, gen)] + [
            factors.keyframe_key(k) for k in self._kf_of_marker.get(marker_id, ())
        ]:
            graph.add(gtsam.PriorFactorPose3(key, self._isam.calculateEstimatePose3(key), weak))
        self._isam.update(graph, gtsam.Values(), self._marker_factors.pop(marker_id, []))
        self._gen[marker_id] = gen + 1
        self.in_graph.discard(marker_id)
        self.markers.pop(marker_id, None)
        self._kf_of_marker.pop(marker_id, None)
        self._bad_streak.pop(marker_id, None)
        self.keyframes = [replace(kf, ids=kf.ids - {marker_id}) for kf in self.keyframes]
        self.version += 1
