"""Incremental marker SLAM on a factor graph (gtsam iSAM2): the orchestration of its parts. Pure.

The parts, each its own module with the details beside the code, none calling back into this one:
``config`` (settings, rejection reasons), ``projection`` (pixels, Jacobians), ``localise`` (scoring IPPE
hypotheses, Gauss-Newton against the map), ``corner_noise`` (the corner sigma from the residuals),
``motion`` (the velocity prediction and the Kalman fusion), ``confirm`` (which IPPE candidate a new
marker enters with), ``graph`` (the map: iSAM2 keyframes, markers, flip re-initialisation), ``batch``
(Levenberg-Marquardt over every frame) and ``world`` (the output frame).

A frame in ``MarkerSlam.update``: the first marker seen anchors the graph (the origin if in view);
the velocity predicts the frame from the last one (across a gap with no marker in view, the dead
reckoning of ``motion``); the frame is located on its own against the map, or else on a pending marker
(its pose returned, nothing mapped), or else, seeing only markers new to the map after a gap, at the
dead-reckoned pose, from which they may be mapped (no pose is returned); its residuals update the corner
noise; markers PnP keeps leaving out are re-initialised; new markers are confirmed; the frame becomes a
keyframe when it adds one or sees the map from a new place, and markers that keyframe reprojects badly
are re-initialised; its own pose is fused with the prediction; and the result is given in ``world``.
The map is built from each frame's own pose, never the fused one (a filtered pose lags the motion).
``update`` is ``localise`` (up to the fused pose: numpy and OpenCV, no gtsam) then ``update_map`` (the
rest); a live caller publishes the pose between the two, so iSAM2's work is not on the frame's path.
``current_map`` reads the graph; ``batch_optimize`` re-solves everything from the frames' records.

Frames: ``internal`` is the graph's frame, ``world`` the output's (``slam.world``). Covariances 6x6,
rotation then translation, right perturbation (see slam.types).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from slam import world
from slam.batch import FrameRecord, batch_optimize
from slam.config import REJECTION_REASONS, EstimatorConfig
from slam.confirm import Confirmation
from slam.corner_noise import CornerNoise
from slam.graph import MarkerGraph
from slam.localise import Localiser, Located
from slam.motion import MotionFilter, Prediction
from slam.projection import up_in_cam
from slam.types import FrameDetections, MapEstimate, MarkerDetection, MarkerEstimate, PoseEstimate
from tellonav.camera import CameraModel
from tellonav.errors import EstimatorError
from tellonav.geometry import Transform
from tellonav.messages import TelloState

__all__ = ["REJECTION_REASONS", "EstimatorConfig", "MarkerSlam"]


@dataclass(frozen=True, eq=False)
class _MapWork:
    """A frame ``localise`` located, waiting for ``update_map``: its index in the frame records, the
    detections with candidates, its own location (``internal`` frame), the velocity's prediction and
    the state it came with."""

    index: int
    dets: tuple[MarkerDetection, ...]
    own: Located
    prediction: Prediction | None
    state: TelloState | None
    coasted: Prediction | None = None  # located only by dead reckoning across a gap


class MarkerSlam:
    """Incremental marker SLAM. ``update`` per frame; ``current_map``; ``batch_optimize``."""

    def __init__(self, camera: CameraModel, config: EstimatorConfig | None = None) -> None:
        self.camera = camera
        self.config = config or EstimatorConfig()
        self._graph = MarkerGraph(camera, self.config)
        self._localiser = Localiser(camera, self.config)
        self._corner_noise = CornerNoise(self.config)
        self._motion = MotionFilter(self.config, camera.body_T_cam)
        self._confirmation = Confirmation(self.config)
        self._frames: list[FrameRecord] = []
        self._rejections: Counter[tuple[int, str]] = Counter()
        self._reinitialised: list[tuple[int, int]] = []  # (stamp_ns, marker_id)
        self._map_cache: MapEstimate | None = None
        self._pending: list[_MapWork] = []  # located frames whose map update is still to come, oldest first

    # --- what it has found -------------------------------------------------------------------------
    @property
    def map_version(self) -> int:
        return self._graph.version

    @property
    def anchored(self) -> bool:
        return self.config.prior_map is not None or self._graph.anchor_id is not None

    @property
    def anchor_id(self) -> int | None:
        """The marker whose frame (with the mount) anchors the graph; None with a prior map or before."""
        return self._graph.anchor_id

    @property
    def keyframe_count(self) -> int:
        return len(self._graph.keyframes)

    @property
    def rejections(self) -> dict[tuple[int, str], int]:
        """Frames in which a detection was not used, per ``(marker_id, reason)``; reasons in
        ``REJECTION_REASONS``. A copy: counting goes on in the estimator."""
        return dict(self._rejections)

    @property
    def reinitialised(self) -> tuple[tuple[int, int], ...]:
        """``(stamp_ns, marker_id)`` of every mapped marker re-initialised as a suspected flip."""
        return tuple(self._reinitialised)

    @property
    def velocity_trusted(self) -> bool:
        """False once the state's velocity has disagreed with the camera too often (it is then unused)."""
        return self._motion.velocity_trusted

    @property
    def corner_sigma_px(self) -> float:
        """The corner noise (px, per coordinate) the estimator now weights new corners with."""
        return self._corner_noise.sigma_px

    @property
    def pending_ids(self) -> tuple[int, ...]:
        """Markers seen but not yet mapped (their IPPE candidate is not confirmed)."""
        return self._confirmation.pending_ids

    def anchored_at_origin(self) -> bool:
        if self.config.prior_map is not None:
            return self.config.prior_map.anchored_at_origin
        return self.config.origin_id in self._graph.markers

    def _world_T_internal(self, markers: dict[int, Transform] | None = None) -> Transform:
        """The graph frame in ``world``, by the origin's pose in ``markers`` (default: the map's)."""
        cfg = self.config
        origin = (self._graph.markers if markers is None else markers).get(cfg.origin_id)
        fixed = cfg.prior_map is not None
        return world.world_T_internal(cfg.origin_id, cfg.origin_mount, self._graph.anchor_id, origin, fixed, cfg.floor)

    # --- one frame ---------------------------------------------------------------------------------
    def update(self, frame: FrameDetections, state: TelloState | None = None) -> PoseEstimate | None:
        """Process one frame: ``localise`` and then ``update_map``; the camera/body pose in ``world`` after
        the map's update (a keyframe's as iSAM2 leaves it), or None while nothing anchors or locates it."""
        located = self.localise(frame, state)
        settled = self.update_map()
        return located if settled is None else settled

    def localise(
        self, frame: FrameDetections, state: TelloState | None = None, settle: bool = True
    ) -> PoseEstimate | None:
        """The fast half of ``update``: the frame located against the map as it stands (no gtsam), fused
        with the velocity's prediction; the pose in ``world``, or None. What it means for the map (new
        markers, a keyframe, suspected flips) waits for ``update_map``, which a live caller runs after
        publishing this pose. Map updates still waiting are done first, so frames stay in order, except
        with ``settle=False`` the newest one: a live caller that found a newer frame waiting localises it
        before the map update of the one before (never more than one map update waits behind a frame).
        The motion model goes on from this pose until its map update settles it."""
        self._settle(keep=0 if settle else 1)
        index = len(self._frames)
        self._frames.append(FrameRecord(frame, state))
        stamp_ns = frame.stamp_ns
        self._motion.observe(state)
        self._graph.heading.observe(state)
        # every frame since the last located one goes through the dead reckoning (integrated per frame)
        coasted = self._motion.coast(stamp_ns, state) if self.anchored else None
        dets = [d for d in frame.detections if d.candidates]
        if not dets:
            return None
        up_cam = None if state is None else up_in_cam(state.roll_rad, state.pitch_rad, self.camera.body_T_cam)
        if not self.anchored:
            self._anchor(dets)
        recent = self._motion.recent(stamp_ns)
        prediction = self._motion.predict(stamp_ns, state) if recent is not None else coasted
        graph = self._graph
        location = self._localiser.locate(
            dets,
            graph.markers,
            graph.sizes,
            self._corner_noise.sigma_px,
            up_cam,
            None if recent is None else recent.internal_T_cam,
            None if prediction is None else prediction.internal_T_cam,
        )
        self._reject(location.rejected)
        if location.residual is not None:
            self._corner_noise.observe(*location.residual)
        own = location.located
        if own is None:
            tracked = self._track_on_pending(index, dets, up_cam)
            if tracked is None and coasted is not None and recent is None:
                self._coast_on(index, dets, coasted, state)
            return tracked
        self._pending.append(_MapWork(index, tuple(dets), own, prediction, state))
        fused = self._motion.peek(own.internal_T_cam, own.covariance, prediction)
        # until update_map settles it
        self._motion.track(stamp_ns, fused.internal_T_cam, fused.covariance, index, state)
        used = tuple(sorted(d.marker_id for d in own.used))
        return self._output(stamp_ns, fused.internal_T_cam, fused.covariance, used, False, own.rms_px)

    def update_map(self) -> PoseEstimate | None:
        """The graph's half of ``update`` for the frames ``localise`` located since the last call, in
        order: suspected flips re-initialised, new markers confirmed, a keyframe (iSAM2) when the frame
        adds a marker or a new view, and the motion model settled on it. The newest one's pose in
        ``world`` after that, or None when no frame waits. The map is built from each frame's own pose,
        not the fused one."""
        return self._settle()

    def _settle(self, keep: int = 0) -> PoseEstimate | None:
        """``update_map``'s work on every waiting frame but the newest ``keep``; what ``localise`` and the
        map's readers call, to keep frames in order. The last settled frame's pose, or None."""
        settled = None
        while len(self._pending) > keep:
            settled = self._settle_one(self._pending.pop(0))
        return settled

    def _coast_on(self, index: int, dets: list[MarkerDetection], coasted: Prediction, state: TelloState | None) -> None:
        """After a gap, a frame that sees only markers the map does not hold waits for ``update_map`` at
        the dead-reckoned pose, which may map them (``_settle_coasted``). A frame where a mapped marker
        failed to locate it is not coasted: its evidence contradicts the map, not only extends it."""
        if not self.config.keep_mapping or any(d.marker_id in self._graph.markers for d in dets):
            return
        own = Located(coasted.internal_T_cam, (), float("nan"), coasted.covariance)
        self._pending.append(_MapWork(index, tuple(dets), own, None, state, coasted))

    def _settle_coasted(self, work: _MapWork) -> PoseEstimate | None:
        """A dead-reckoned frame's map update: new markers confirmed from its pose enter in a keyframe held
        by a prior at that pose with the dead reckoning's covariance (nothing else in the graph sees
        them yet); the batch links it to the frame before the gap by the dead reckoning instead, and
        keeps the prior only where it cannot (that frame not in the batch, or the velocity dropped).
        Nothing is published from it: the pose is not the corners', and a controller should not be
        steered by it."""
        coasted = work.coasted
        assert coasted is not None
        index, dets, state = work.index, list(work.dets), work.state
        graph = self._graph
        stamp_ns = self._frames[index].detections.stamp_ns
        internal_T_cam = coasted.internal_T_cam
        new = self._confirmation.new_markers(
            dets, internal_T_cam, set(), graph.markers, graph.in_graph, index, self._corner_noise.sigma_px
        )
        self._reject(new.rejected)
        rec = replace(self._frames[index], internal_T_cam=internal_T_cam)
        if new.added:
            sigma_px = self._corner_noise.sigma_px
            internal_T_cam = graph.add_keyframe(
                internal_T_cam, [], new.added, state, sigma_px, stamp_ns, coasted.covariance
            )
            keyframe_index = len(graph.keyframes) - 1
            for i in graph.keyframe_outliers(keyframe_index, [], new.added):
                self._reinitialise(stamp_ns, i)
            used_gens = {d.marker_id: graph.generation(d.marker_id) for d, _ in new.added}
            rec = replace(
                rec,
                internal_T_cam=internal_T_cam,
                keyframe_index=keyframe_index,
                motion_from=coasted.from_frame,
                used_gens=used_gens,
                motion_delta=coasted.delta,
                prior_covariance=coasted.covariance,
            )
            self._track_settled(stamp_ns, internal_T_cam, coasted.covariance, index, state)
        self._frames[index] = rec
        return None

    def _settle_one(self, work: _MapWork) -> PoseEstimate | None:
        if work.coasted is not None:
            return self._settle_coasted(work)
        index, dets, state, prediction = work.index, list(work.dets), work.state, work.prediction
        frame = self._frames[index].detections
        stamp_ns = frame.stamp_ns
        graph = self._graph
        # A marker the map update of an earlier frame re-initialised after this frame was located no
        # longer has its variables in the graph: this frame's map update leaves it out. (In order, none is.)
        own = work.own
        if any(d.marker_id not in graph.markers for d in own.used):
            own = replace(own, used=tuple(d for d in own.used if d.marker_id in graph.markers))
        used_ids = {d.marker_id for d in own.used}
        for i in graph.suspects(dets, used_ids):
            self._reinitialise(stamp_ns, i)
        sigma_px = self._corner_noise.sigma_px
        new = self._confirmation.new_markers(
            dets, own.internal_T_cam, used_ids, graph.markers, graph.in_graph, index, sigma_px
        )
        self._reject(new.rejected)
        internal_T_cam = own.internal_T_cam  # the map is built from the frame's own pose, not the fused one
        keyframe = bool(new.added) or graph.needs_keyframe(internal_T_cam, used_ids)
        keyframe_index = None
        if keyframe:
            # The keyframe's marginal covariance also holds the map's uncertainty, which the prediction
            # (located in the same map) shares: fusing with it would let a stale prediction drag the
            # keyframe. Every frame is fused with its covariance given the map, as non-keyframes are.
            internal_T_cam = graph.add_keyframe(internal_T_cam, own.used, new.added, state, sigma_px, stamp_ns)
            keyframe_index = len(graph.keyframes) - 1
            for i in graph.keyframe_outliers(keyframe_index, own.used, new.added):
                self._reinitialise(stamp_ns, i)
        fused = self._motion.fuse(internal_T_cam, own.covariance, prediction)
        used_gens = {i: graph.generation(i) for i in used_ids | {d.marker_id for d, _ in new.added}}
        rec = FrameRecord(
            frame, state, fused.internal_T_cam, keyframe_index, fused.motion_from, used_gens, fused.motion_delta
        )
        self._frames[index] = rec
        self._track_settled(stamp_ns, fused.internal_T_cam, fused.covariance, index, state)
        return self._output(stamp_ns, fused.internal_T_cam, fused.covariance, rec.used_ids, keyframe, own.rms_px)

    def _track_settled(
        self, stamp_ns: int, internal_T_cam: Transform, covariance: np.ndarray, index: int, state: TelloState | None
    ) -> None:
        """The motion model goes on from frame ``index`` as its map update left it, unless a newer frame
        was located meanwhile (that one goes on from its own pose)."""
        last = self._motion.last
        if last is None or last.frame_index <= index:
            self._motion.track(stamp_ns, internal_T_cam, covariance, index, state)

    def _track_on_pending(
        self, index: int, dets: list[MarkerDetection], up_cam: np.ndarray | None
    ) -> PoseEstimate | None:
        """No mapped marker locates the frame: keep tracking on a pending marker (``Localiser.on_pending``);
        nothing is added to the map and no view is counted for confirmation."""
        rec = self._frames[index]
        stamp_ns = rec.detections.stamp_ns
        recent = self._motion.recent(stamp_ns)
        if not self.config.track_pending or recent is None:
            return None
        located = self._localiser.on_pending(
            dets, self._confirmation.latest_candidates(), self._corner_noise.sigma_px, up_cam, recent.internal_T_cam
        )
        if located is None:
            return None
        self._frames[index] = replace(rec, internal_T_cam=located.internal_T_cam)
        self._motion.track(stamp_ns, located.internal_T_cam, located.covariance, index, rec.state)
        return self._output(stamp_ns, located.internal_T_cam, located.covariance, (), False, located.rms_px)

    def _output(
        self,
        stamp_ns: int,
        internal_T_cam: Transform,
        cov_cam: np.ndarray,
        used: tuple[int, ...],
        keyframe: bool,
        rms_px: float,
    ) -> PoseEstimate:
        world_T_cam = self._world_T_internal() * internal_T_cam
        return world.pose_estimate(stamp_ns, world_T_cam, cov_cam, self.camera.body_T_cam, used, keyframe, rms_px)

    def _anchor(self, dets: list[MarkerDetection]) -> None:
        """The origin if it is in view, else the marker whose best candidate fits best, anchors the graph."""
        by_id = {d.marker_id: d for d in dets}
        d = by_id.get(self.config.origin_id)
        if d is None:
            d = min(dets, key=lambda x: x.candidates[0].reprojection_error_px)
        self._graph.anchor(d.marker_id, d.size_m, world.mount_transform(self.config.origin_mount))

    def _reject(self, rejected: Iterable[tuple[int, str]]) -> None:
        self._rejections.update(rejected)

    def _reinitialise(self, stamp_ns: int, marker_id: int) -> None:
        """A suspected flip: out of the graph, and back to confirmation from nothing."""
        self._graph.reinitialise(marker_id)
        self._confirmation.drop(marker_id)
        self._reject([(marker_id, "suspect_flip")])
        self._reinitialised.append((stamp_ns, marker_id))

    def resolve_pending(self) -> tuple[int, ...]:
        """Map every pending marker from the evidence there is: for input that will bring no further
        view (a single photo). Per marker, its latest view's candidate (``Confirmation.settle``) enters,
        observed by that view's keyframe (or a new one). Returns the ids added."""
        self._settle()
        graph = self._graph
        sigma_px = self._corner_noise.sigma_px
        added = []
        for v in self._confirmation.latest_views():
            rec = self._frames[v.frame_index]
            if rec.internal_T_cam is None:
                continue
            i = v.detection.marker_id
            chosen = self._confirmation.settle(v, graph.markers, sigma_px)
            keyframe_index = rec.keyframe_index
            if keyframe_index is not None:
                graph.observe_in_keyframe(keyframe_index, v.detection, chosen, sigma_px)
            else:
                ids = set(rec.used_ids) & graph.in_graph
                used = [d for d in rec.detections.detections if d.marker_id in ids]
                graph.add_keyframe(
                    rec.internal_T_cam, used, [(v.detection, chosen)], rec.state, sigma_px, rec.detections.stamp_ns
                )
                keyframe_index = len(graph.keyframes) - 1
            used_gens = rec.used_gens | {i: graph.generation(i)}
            self._frames[v.frame_index] = replace(rec, keyframe_index=keyframe_index, used_gens=used_gens)
            added.append(i)
        for i in added:
            self._confirmation.drop(i)
        return tuple(added)

    # --- the map -----------------------------------------------------------------------------------
    def current_map(self) -> MapEstimate:
        """The marker map in ``world`` with 6x6 covariances (cached until the map changes)."""
        if self._map_cache is not None and self._map_cache.version == self._graph.version:
            return self._map_cache
        graph = self._graph
        world_T_internal = self._world_T_internal()
        markers = []
        for i in sorted(graph.markers):
            if i in graph.in_graph:
                internal_T_marker, cov = graph.estimate(i), graph.covariance(i)
            elif i in graph.prior_cov:
                internal_T_marker, cov = graph.markers[i], graph.prior_cov[i]
            else:
                continue
            markers.append(MarkerEstimate(i, graph.sizes[i], world_T_internal * internal_T_marker, cov))
        self._map_cache = self._map(markers)
        return self._map_cache

    def _map(self, markers: list[MarkerEstimate]) -> MapEstimate:
        prior = self.config.prior_map
        return MapEstimate(
            origin_id=self.config.origin_id,
            dictionary=prior.dictionary if prior is not None else self.config.dictionary,
            markers=tuple(markers),
            version=self._graph.version,
            anchored_at_origin=self.anchored_at_origin(),
        )

    def batch_optimize(
        self, max_iterations: int = 100, covariances: bool = True, frame_covariances: bool = True
    ) -> tuple[MapEstimate, list[PoseEstimate]]:
        """Levenberg-Marquardt over every located frame and every mapped marker (``slam.batch``), from the
        incremental solution. Returns the map and one PoseEstimate per located frame (in input order).

        ``frame_covariances=False`` leaves the frames' covariances NaN: each costs a marginal of the full
        graph (milliseconds apiece), which dominates a long flight's build, and a trajectory file does
        not carry them. Marker covariances (``covariances``) are few and always worth computing."""
        self._settle()
        if not self._graph.in_graph:
            raise EstimatorError("batch_optimize: no marker has been mapped yet")
        solution = batch_optimize(
            self._graph,
            self._frames,
            self._localiser,
            self._motion,
            self._corner_noise.sigma_px,
            max_iterations,
            covariances,
            frame_covariances,
        )
        world_T_internal = self._world_T_internal({i: pose for i, (pose, _) in solution.markers.items()})
        markers = [
            MarkerEstimate(i, self._graph.sizes[i], world_T_internal * pose, cov)
            for i, (pose, cov) in sorted(solution.markers.items())
        ]
        body_T_cam = self.camera.body_T_cam
        poses = [
            world.pose_estimate(
                rec.detections.stamp_ns, world_T_internal * internal_T_cam, cov, body_T_cam, rec.used_ids
            )
            for rec, internal_T_cam, cov in solution.frames
        ]
        return self._map(markers), poses
