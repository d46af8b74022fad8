"""Incremental marker SLAM on a factor graph (gtsam iSAM2). Pure: no I/O, no clock, no globals.

Design (why):
- Every observation is a C++ ``gtsam_unstable.ProjectionFactorPPPCal3DS2`` per marker corner: the marker
  node holds ``marker_T_world``, the camera node ``world_T_cam``; the factor projects the corner (a Point3
  in the marker's own frame, a constant held by a tight prior) through ``marker_T_world * world_T_cam``
  with the camera's distortion. C++ factors linearise ~25x faster than a Python CustomFactor, which is
  what keeps a keyframe update within a few ms. Each corner is its own 2-vector factor with a Huber
  kernel in units of ``corner_sigma_px``, so one bad corner does not down-weight the other three.
  Cameras whose distortion Cal3DS2 cannot hold (k3 != 0) get their corners undistorted first.
- Nodes are KEYFRAMES only: a frame becomes one when a new marker is added, or when the camera is
  farther than ``keyframe_translation_m`` / turned more than ``keyframe_rotation_deg`` from every
  keyframe that saw all of the markers now in view. Hovering adds nothing, so the graph (and the update
  cost) grows with the explored space, not with flight time.
- Every frame is localised against the current map by a Huber-weighted Gauss-Newton over the corners of
  every visible mapped marker (with gravity), with a 6x6 covariance from the reprojection Jacobian (map
  uncertainty not included). It starts from a recent pose (moved by the velocity) when that already
  explains the markers in view; otherwise from the best IPPE hypothesis:
- IPPE ambiguity: the camera hypothesis of each (marker, candidate) pair is scored by how well it explains
  every mapped marker in view, by agreement with gravity (state roll/pitch) and with the last pose.
  A new marker's candidate must lie flat on the floor (if ``floor``). Without ``floor``, ONE view settles
  it when the evidence is clear: the rival reprojects ``single_view_ratio`` times worse, or (structure,
  a scoring term, not a rule: markers may be on floors, walls or anywhere) the candidate's normal is
  within ``structure_agree_deg`` of a co-visible mapped marker's normal, of world up or of horizontal
  while the rival's is farther than ``structure_reject_deg`` and reprojection does not contradict it.
  Otherwise it must be CONFIRMED by several localised views: each view gives both candidates as
  ``internal_T_marker``; the right solution stays put while the wrong one moves with the viewpoint, so a
  candidate enters once it agrees (``confirm_angle_deg`` and ``confirm_distance_frac`` of the range) with
  at least ``confirm_views - 1`` earlier views AND at least two more views than the rival does. While
  both fit every view (a small viewpoint change moves the wrong one little) the marker waits; only after
  ``confirm_max_views`` such views does the candidate whose matching reprojection errors sum lower by
  ``ambiguity_ratio`` win. Candidates within ``confirm_angle_deg`` of each other, or whose rival
  reprojects worse than ``max_reprojection_px``, are not ambiguous and enter at once.
  ``resolve_pending`` maps what is still pending from its latest view (for a single photo, where no
  further view will come).
- Pending markers never cost tracking: a frame with no mapped marker in view is localised on a pending
  marker's candidate when it agrees with the last pose (``track_pending_deg`` / ``track_pending_m``);
  the pose is returned (``markers_seen`` empty) but nothing is added and no confirmation view counted.
- After the fact: right after each keyframe update, a marker whose corners that keyframe reprojects worse
  than ``max_reprojection_px`` while another marker fits, or a mapped marker that PnP leaves out
  ``suspect_frames`` frames in a row, is taken for a flip that got in: its corner factors are removed
  from iSAM2 (its old variables stay, held by a weak prior), it gets a new key generation and re-enters
  through confirmation. Counted as ``suspect_flip``.
- ``rejections`` counts, per ``(marker_id, reason)``, every frame in which a detection was not used
  (reasons in ``REJECTION_REASONS``), for the offline summary.
- Optional factors: ``AttitudeFactorPose3`` (gravity from the state's roll/pitch) and a ToF height prior
  on keyframes; the ``floor`` prior on every marker (attitude + z).
- Velocity (``use_velocity``): the state's body velocity, integrated between consecutive frames, is a
  motion model. Online, each frame is first located on its own (the map, keyframes and new markers are
  built from that pose: a filtered pose lags the motion and would put the lag into the map); then it is
  fused with the prediction from the last frame in one information-form Kalman update, which averages
  the per-frame corner noise over ~10 frames. A frame whose innovation exceeds ``motion_gate_chi2`` (a
  jump, a map update that moved it, a wrong velocity) is not fused and the filter restarts from it; if
  most predictions are turned down over ``velocity_check_frames``, the velocity is dropped for the
  flight (``velocity_trusted``). In the batch, a ``BetweenFactorPose3`` links each pair of frames the
  online filter fused. Not between keyframes: over their 0.5-5 s gaps whole-dm/s velocity is a 5-50 cm
  guess, far weaker than the corners.
- Corner noise (``adapt_corner_sigma``): pooled PnP residuals of clean frames give the corner sigma new
  corner factors and the per-frame covariances use, so corners are weighed right against the state's
  factors and the motion model whatever the camera's blur and compression.
- ``batch_optimize`` rebuilds the graph with EVERY localised frame as a node and runs Levenberg-Marquardt
  from the incremental solution.

Frames: ``world`` is the origin marker's frame (floor mount) or that frame turned +90 deg about its x
axis (wall mount). Until/unless the origin is seen the graph is anchored at the first marker seen (with
the same mount); when the origin appears later all outputs are re-expressed in its frame.
Covariances: 6x6, rotation then translation, right perturbation (see slam.types).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import cv2
import gtsam
import numpy as np

from slam import factors as fx
from slam.types import FrameDetections, MapEstimate, MarkerDetection, MarkerEstimate, PoseEstimate
from tellonav.camera import CameraModel
from tellonav.errors import ConfigError, EstimatorError
from tellonav.geometry import Transform, adjoint, rot_x, so3_exp, so3_log
from tellonav.markers import marker_corners
from tellonav.messages import TelloState

_EZ = np.array([0.0, 0.0, 1.0])

REJECTION_REASONS: dict[str, str] = {
    "waiting_for_views": "new marker held back: its IPPE candidate is not yet confirmed by enough views",
    "ambiguous_flip": "new marker held back: enough views, but both IPPE candidates still fit them",
    "not_on_floor": "new marker held back (floor): neither IPPE candidate lies flat on the floor",
    "reprojection": "mapped marker left out of a frame: PnP reprojection above max_reprojection_px",
    "size_mismatch": "detection's marker size differs from the mapped marker's",
    "suspect_flip": "mapped marker re-initialised: a keyframe or suspect_frames frames in a row reprojected it badly",
}


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator settings. Pixels, metres, radians (``_deg`` where it says so)."""

    origin_id: int = 1
    origin_mount: str = "floor"  # "floor" | "wall"
    dictionary: str = "DICT_7X7_100"  # only recorded in the MapEstimate
    corner_sigma_px: float = 1.0  # the corner noise to start from (and to keep, without adapt_corner_sigma)
    # Follow the corner noise the frames actually show (pooled PnP residuals over the last
    # corner_sigma_window frames): blur, compression and range change it, and a graph weighted for the
    # wrong noise trusts the corners too much or too little against the state's factors and the motion.
    adapt_corner_sigma: bool = True
    corner_sigma_window: int = 300
    corner_sigma_min_px: float = 0.3
    corner_sigma_max_px: float = 5.0
    # In sigmas of a corner's 2-D error norm (Rayleigh for Gaussian noise: 1.5 would down-weight a third
    # of good corners, 3.0 about 1 %); <= 0 disables the robust kernel.
    huber_k: float = 3.0
    keyframe_translation_m: float = 0.15
    keyframe_rotation_deg: float = 10.0
    use_attitude: bool = True
    attitude_sigma_rad: float = 0.01  # the Tello reports whole degrees (0.29 deg std) plus IMU error
    use_tof: bool = False
    tof_sigma_m: float = 0.03
    use_velocity: bool = True
    # whole dm/s read at 10 Hz: rounding and staleness alone are 0.02-0.025 m/s on the simulator's
    # flights; the real drone's optical-flow velocity is noisier, hence the margin
    velocity_sigma_mps: float = 0.05
    rotation_rate_sigma_radps: float = 1.0  # the state has no gyro rates: rotation is a random walk
    motion_gate_chi2: float = 22.5  # a frame this far (6-dof chi-square, ~99.9 %) from the prediction resets it
    # If the gate turns down more than half the predictions over this many frames, the state's velocity
    # is taken to disagree with the camera (a frame or sign convention the driver has wrong, an optical-flow
    # sensor that has lost the floor) and is not used again in this flight: see ``velocity_trusted``.
    velocity_check_frames: int = 90
    floor: bool = False
    floor_z_m: float = 0.0
    floor_sigma_rad: float = 0.002
    floor_sigma_m: float = 0.002
    anchor_sigma: float = 1e-6  # rad and m: the anchor marker's prior (it defines the frame)
    max_reprojection_px: float = 4.0  # a mapped marker worse than this in PnP is left out of the frame
    ambiguity_ratio: float = 1.5  # undecided after confirm_max_views: summed err(rival)/err(best) above this
    single_view_ratio: float = 3.0  # one view settles a new marker when err(rival)/err(best) exceeds this
    structure_agree_deg: float = 5.0  # ... or when its normal is this close to a co-visible marker's / gravity
    structure_reject_deg: float = 15.0  # ... and the rival's is farther than this
    confirm_views: int = 3  # views a new non-floor marker's candidate must agree across
    confirm_angle_deg: float = 10.0  # two views agree on a marker within this rotation ...
    confirm_distance_frac: float = 0.05  # ... and this fraction of the camera-to-marker range (>= 3 cm)
    confirm_max_views: int = 12  # pending views kept per marker
    suspect_frames: int = 5  # consecutive reprojection failures that re-initialise a mapped marker
    track_pending: bool = True  # with no mapped marker in view, a pending marker's candidate may give the pose
    track_pending_deg: float = 15.0  # ... when it is this close to the last pose's rotation ...
    track_pending_m: float = 0.3  # ... and position
    floor_tolerance_deg: float = 25.0  # a new floor marker's z must be this close to world up
    gravity_weight_px_per_deg: float = 0.5
    motion_weight_px_per_deg: float = 0.2
    recent_ns: int = 500_000_000  # the last pose predicts the next for this long
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    prior_map: MapEstimate | None = None
    keep_mapping: bool = True

    def __post_init__(self) -> None:
        if self.origin_mount not in ("floor", "wall"):
            raise ConfigError(f"origin_mount must be 'floor' or 'wall', got {self.origin_mount!r}")
        if not self.corner_sigma_px > 0:
            raise ConfigError("corner_sigma_px must be > 0")
        if not 0 < self.corner_sigma_min_px <= self.corner_sigma_max_px or self.corner_sigma_window < 1:
            raise ConfigError("need 0 < corner_sigma_min_px <= corner_sigma_max_px and corner_sigma_window >= 1")
        if self.keyframe_translation_m < 0 or self.keyframe_rotation_deg < 0:
            raise ConfigError("keyframe thresholds must be >= 0")
        if self.confirm_views < 1 or self.confirm_max_views < self.confirm_views:
            raise ConfigError("confirm_views must be >= 1 and <= confirm_max_views")
        if self.suspect_frames < 1:
            raise ConfigError("suspect_frames must be >= 1")
        if not (self.velocity_sigma_mps > 0 and self.rotation_rate_sigma_radps > 0):
            raise ConfigError("velocity_sigma_mps and rotation_rate_sigma_radps must be > 0")
        if self.velocity_check_frames < 1:
            raise ConfigError("velocity_check_frames must be >= 1")


def failure_reason(e: BaseException) -> str:
    """The first lines of an exception's text (gtsam's run on to a paragraph of advice)."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return " ".join(lines[:2]) if lines else type(e).__name__


def mount_transform(mount: str) -> Transform:
    """``world_T_marker`` of the origin marker: identity on the floor, +90 deg about x on a wall."""
    return Transform.identity() if mount == "floor" else Transform(rot_x(math.pi / 2), np.zeros(3))


@dataclass
class _Frame:
    """One frame's inputs and what the incremental estimator made of it (graph frame)."""

    detections: FrameDetections
    state: TelloState | None
    internal_T_cam: Transform | None = None
    keyframe_index: int | None = None
    motion_from: int | None = None  # the frame whose pose the velocity predicted this one from (it agreed)
    used_gens: dict[int, int] = field(default_factory=dict)  # marker id -> key generation it was used at

    @property
    def used_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self.used_gens))


@dataclass(frozen=True)
class _Track:
    """The last located frame: what the next frame is predicted from."""

    stamp_ns: int
    internal_T_cam: Transform
    covariance: np.ndarray  # 6x6, right perturbation
    frame_index: int


@dataclass
class _Keyframe:
    position: np.ndarray
    axis: np.ndarray  # optical axis (cam z) in the graph frame
    ids: frozenset[int]


@dataclass
class _Localised:
    internal_T_cam: Transform
    used: list[MarkerDetection]
    rms_px: float
    covariance: np.ndarray


@dataclass
class _View:
    """One view of a not yet mapped marker: its IPPE candidates as ``internal_T_marker``."""

    poses: list[Transform]
    errs: list[float]
    range_m: float
    frame_index: int = -1
    detection: MarkerDetection | None = None
    covisible: tuple[int, ...] = ()


@dataclass
class _Pending:
    views: list[_View] = field(default_factory=list)


def _projection_jacobian(camera: CameraModel, p_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) of camera-frame points and d pixels / d xi (2N, 6) for ``world_T_cam * Exp(xi)``."""
    px, jac = cv2.projectPoints(p_c.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.D)
    jp = np.asarray(jac)[:, 3:6]  # d pixel / d point (camera frame), stacked (2N, 3)
    n = p_c.shape[0]
    skew = np.zeros((n, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -p_c[:, 2], p_c[:, 1], -p_c[:, 0]
    skew -= np.transpose(skew, (0, 2, 1))
    jp3 = jp.reshape(n, 2, 3)
    # world_T_cam Exp(xi): p_c' = Exp(-xi) p_c ≈ p_c + [p_c]x w - v
    return np.concatenate([jp3 @ skew, -jp3], axis=2).reshape(2 * n, 6), px.reshape(-1, 2)


def pnp_covariance(
    camera: CameraModel, cam_T_world: Transform, world_points: np.ndarray, sigma_px: float
) -> np.ndarray:
    """6x6 covariance of ``world_T_cam`` (right perturbation, camera frame) from reprojection Jacobians."""
    J, _ = _projection_jacobian(camera, cam_T_world.apply(world_points))
    info = J.T @ J / sigma_px**2
    return np.linalg.inv(info + 1e-12 * np.eye(6))


def marker_rms_px(
    camera: CameraModel, cam_T_world: Transform, world_corners: np.ndarray, corners_px: np.ndarray
) -> float:
    """RMS reprojection error (px) of one marker's corners seen from ``cam_T_world``; inf if one is behind."""
    if np.any(cam_T_world.apply(world_corners)[:, 2] <= 0):
        return math.inf
    px = reprojection_px(camera, cam_T_world, world_corners)
    return float(np.sqrt(np.mean(np.sum((px - corners_px) ** 2, axis=1))))


def _prior_residual(T: Transform, predicted: Transform) -> np.ndarray:
    """``Log(predicted^-1 T)`` to first order, rotation then translation (in the predicted frame)."""
    return np.concatenate([so3_log(predicted.R.T @ T.R), predicted.R.T @ (T.t - predicted.t)])


def reprojection_px(camera: CameraModel, cam_T_world: Transform, world_points: np.ndarray) -> np.ndarray:
    """Distorted pixels (N, 2) of world points seen from ``cam_T_world``."""
    px, _ = cv2.projectPoints(
        np.asarray(world_points, dtype=np.float64).reshape(-1, 1, 3),
        cam_T_world.rvec(),
        cam_T_world.t,
        camera.K,
        camera.D,
    )
    return px.reshape(-1, 2)


class MarkerSlam:
    """Incremental marker SLAM. ``update`` per frame; ``current_map``; ``batch_optimize``."""

    def __init__(
        self,
        camera: CameraModel,
        config: EstimatorConfig | None = None,
        prior_map: MapEstimate | None = None,
        keep_mapping: bool | None = None,
    ) -> None:
        self.camera = camera
        self.config = config or EstimatorConfig()
        self.prior_map = prior_map if prior_map is not None else self.config.prior_map
        self.keep_mapping = self.config.keep_mapping if keep_mapping is None else keep_mapping
        self._gcam = fx.GraphCamera(camera)
        self._sigma_px = self.config.corner_sigma_px
        self._noise = fx.corner_noise(self._sigma_px, self.config.huber_k)
        self._residuals: deque[tuple[float, int]] = deque(maxlen=self.config.corner_sigma_window)
        self._residual_sq_px2 = 0.0  # sums over ``_residuals``, kept as frames come and go
        self._residual_dof = 0
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self._mount = mount_transform(self.config.origin_mount)
        # Graph frame ("internal"): the prior map's world, or the anchor marker's frame with the mount.
        self._anchor_id: int | None = None
        self._markers: dict[int, Transform] = {}  # internal_T_marker, refreshed after keyframe updates
        self._sizes: dict[int, float] = {}
        self._in_graph: set[int] = set()
        self._keyframes: list[_Keyframe] = []
        self._kf_of_marker: dict[int, list[int]] = {}
        self._frames: list[_Frame] = []
        self._pending: dict[int, _Pending] = {}
        self._rejections: Counter[tuple[int, str]] = Counter()
        self._gen: dict[int, int] = {}  # key generation per marker (grows on re-initialisation)
        self._marker_factors: dict[int, list[int]] = {}  # iSAM2 indices of each marker's corner factors
        self._bad_streak: dict[int, int] = {}
        self._reinitialised: list[tuple[int, int]] = []  # (stamp_ns, marker_id)
        self._last: _Track | None = None
        self._fused_recent: deque[bool] = deque(maxlen=max(1, self.config.velocity_check_frames))
        self._velocity_trusted = True
        self._map_version = 0
        self._map_cache: MapEstimate | None = None
        self._prior_cov: dict[int, np.ndarray] = {}
        if self.prior_map is not None:
            for m in self.prior_map.markers:
                self._markers[m.marker_id] = m.world_T_marker
                self._sizes[m.marker_id] = m.size_m
                self._prior_cov[m.marker_id] = np.asarray(m.covariance, dtype=np.float64)

    # ---------------------------------------------------------------------------------------------
    @property
    def map_version(self) -> int:
        return self._map_version

    @property
    def anchored(self) -> bool:
        return self.prior_map is not None or self._anchor_id is not None

    @property
    def anchor_id(self) -> int | None:
        """The marker whose frame (with the mount) anchors the graph; None with a prior map or before."""
        return self._anchor_id

    @property
    def keyframe_count(self) -> int:
        return len(self._keyframes)

    @property
    def rejections(self) -> dict[tuple[int, str], int]:
        """Frames in which a detection was not used, per ``(marker_id, reason)``; reasons in
        ``REJECTION_REASONS``. A copy: counting goes on in the estimator."""
        return dict(self._rejections)

    @property
    def reinitialised(self) -> tuple[tuple[int, int], ...]:
        """``(stamp_ns, marker_id)`` of every mapped marker re-initialised as a suspected flip."""
        return tuple(self._reinitialised)

    def _reject(self, marker_id: int, reason: str) -> None:
        self._rejections[(marker_id, reason)] += 1

    def world_T_internal(self) -> Transform:
        """Graph frame to output world: identity unless anchored away from the (later seen) origin."""
        if self.prior_map is not None or self._anchor_id in (None, self.config.origin_id):
            return Transform.identity()
        origin = self._markers.get(self.config.origin_id)
        if origin is None:
            return Transform.identity()
        return self._mount * origin.inverse()

    def anchored_at_origin(self) -> bool:
        if self.prior_map is not None:
            return self.prior_map.anchored_at_origin
        return self.config.origin_id in self._markers

    # ---------------------------------------------------------------------------------------------
    def update(self, frame: FrameDetections, state: TelloState | None = None) -> PoseEstimate | None:
        """Process one frame; the camera/body pose in ``world``, or None while nothing anchors or locates it."""
        rec = _Frame(frame, state)
        self._frames.append(rec)
        dets = [d for d in frame.detections if d.candidates]
        if not dets:
            return None
        up_cam = self._up_cam(state)
        if not self.anchored:
            self._anchor(dets, up_cam)
        prior = self._predict(frame.stamp_ns, state)
        loc = self._localise(frame.stamp_ns, dets, up_cam, None if prior is None else prior[0])
        if loc is None:
            return self._track_on_pending(rec, dets, up_cam)
        # The map is built from each frame's own evidence (``raw``); only the output and the next
        # prediction are filtered: a filtered pose lags the motion a little, and keyframes or new markers
        # placed from it would carry that lag into the map.
        raw_T_cam, raw_cov = loc.internal_T_cam, loc.covariance
        used_ids = {d.marker_id for d in loc.used}
        self._check_suspects(frame.stamp_ns, dets, used_ids)
        new = self._new_markers(dets, raw_T_cam, used_ids)
        keyframe = bool(new) or self._needs_keyframe(raw_T_cam, used_ids)
        isam_ms = 0.0
        if keyframe:
            # The keyframe's marginal covariance also holds the map's uncertainty, which the prediction
            # (located in the same map) shares: fusing with it would let a stale prediction drag the
            # keyframe. Every frame is fused with its covariance given the map, as non-keyframes are.
            raw_T_cam, _ = self._add_keyframe(raw_T_cam, loc.used, new, state)
            rec.keyframe_index = len(self._keyframes) - 1
            self._check_keyframe_residuals(frame.stamp_ns, rec.keyframe_index, loc.used, new)
        internal_T_cam, cov_cam, fused = self._fuse(raw_T_cam, raw_cov, prior)
        if fused:
            assert self._last is not None  # a prediction came from it
            rec.motion_from = self._last.frame_index
        if prior is not None:
            self._check_velocity(fused)
        rec.internal_T_cam = internal_T_cam
        rec.used_gens = {i: self._gen.get(i, 0) for i in used_ids | {d.marker_id for d, _ in new}}
        self._last = _Track(frame.stamp_ns, internal_T_cam, cov_cam, len(self._frames) - 1)
        W = self.world_T_internal()
        world_T_cam = W * internal_T_cam
        cam_T_body = self.camera.body_T_cam.inverse()
        A = adjoint(self.camera.body_T_cam)
        return PoseEstimate(
            stamp_ns=frame.stamp_ns,
            world_T_body=world_T_cam * cam_T_body,
            world_T_cam=world_T_cam,
            covariance_body=A @ cov_cam @ A.T,
            covariance_cam=cov_cam,
            markers_seen=rec.used_ids,
            keyframe=keyframe,
            reprojection_rms_px=loc.rms_px,
            extra={"isam_ms": isam_ms},
        )

    def _pose_estimate(
        self,
        stamp_ns: int,
        internal_T_cam: Transform,
        cov_cam: np.ndarray,
        used: tuple[int, ...],
        keyframe: bool,
        rms_px: float,
    ) -> PoseEstimate:
        world_T_cam = self.world_T_internal() * internal_T_cam
        A = adjoint(self.camera.body_T_cam)
        return PoseEstimate(
            stamp_ns=stamp_ns,
            world_T_body=world_T_cam * self.camera.body_T_cam.inverse(),
            world_T_cam=world_T_cam,
            covariance_body=A @ cov_cam @ A.T,
            covariance_cam=cov_cam,
            markers_seen=used,
            keyframe=keyframe,
            reprojection_rms_px=rms_px,
            extra={"isam_ms": 0.0},
        )

    def _track_on_pending(
        self, rec: _Frame, dets: list[MarkerDetection], up_cam: np.ndarray | None
    ) -> PoseEstimate | None:
        """No mapped marker localises the frame: keep tracking on a pending (not yet mapped) marker.

        Each pending marker's latest-view candidates (``internal_T_marker``) with this frame's candidates
        give camera hypotheses; the best (reprojection + gravity + motion) is used if it is within
        ``track_pending_deg`` / ``track_pending_m`` of the last pose. Nothing is added to the map and no
        view is counted for confirmation (the pose comes from the marker itself)."""
        cfg = self.config
        stamp_ns = rec.detections.stamp_ns
        recent = self._recent(stamp_ns)
        if not cfg.track_pending or recent is None:
            return None
        last = recent.internal_T_cam
        best: tuple[float, Transform, np.ndarray, np.ndarray] | None = None
        for d in dets:
            pend = self._pending.get(d.marker_id)
            if pend is None or not pend.views:
                continue
            for internal_T_marker in pend.views[-1].poses:
                wp = internal_T_marker.apply(marker_corners(d.size_m))
                for c in d.candidates:
                    h = internal_T_marker * c.cam_T_marker.inverse()
                    if h.angle_to(last) > math.radians(cfg.track_pending_deg):
                        continue
                    if float(np.linalg.norm(h.t - last.t)) > cfg.track_pending_m:
                        continue
                    cost = self._hypothesis_cost(h, wp, d.corners_px, up_cam, last)
                    if best is None or cost < best[0]:
                        best = (cost, h, wp, d.corners_px)
        if best is None:
            return None
        internal_T_cam, cov = self._refine(best[1], best[2], best[3], up_cam)
        rms = marker_rms_px(self.camera, internal_T_cam.inverse(), best[2], best[3])
        if rms > cfg.max_reprojection_px:
            return None
        rec.internal_T_cam = internal_T_cam
        self._last = _Track(stamp_ns, internal_T_cam, cov, len(self._frames) - 1)
        return self._pose_estimate(stamp_ns, internal_T_cam, cov, (), False, rms)

    # ---------------------------------------------------------------------------------------------
    def _up_cam(self, state: TelloState | None) -> np.ndarray | None:
        if state is None:
            return None
        return fx.up_in_cam(state.roll_rad, state.pitch_rad, self.camera.body_T_cam)

    def _anchor(self, dets: list[MarkerDetection], up_cam: np.ndarray | None) -> None:
        by_id = {d.marker_id: d for d in dets}
        d = by_id.get(self.config.origin_id)
        if d is None:
            d = min(dets, key=lambda x: x.candidates[0].reprojection_error_px)
        self._anchor_id = d.marker_id
        self._markers[d.marker_id] = self._mount
        self._sizes[d.marker_id] = d.size_m

    def _hypothesis_cost(
        self,
        internal_T_cam: Transform,
        wp: np.ndarray,
        ip: np.ndarray,
        up_cam: np.ndarray | None,
        last: Transform | None,
    ) -> float:
        """``_hypothesis_costs`` of one hypothesis."""
        return float(self._hypothesis_costs([internal_T_cam], wp, ip, up_cam, last)[0])

    def _hypothesis_costs(
        self,
        hyps: list[Transform],
        wp: np.ndarray,
        ip: np.ndarray,
        up_cam: np.ndarray | None,
        last: Transform | None,
    ) -> np.ndarray:
        """Per ``internal_T_cam`` hypothesis: the median per-marker reprojection RMS (px) of all mapped
        markers in view, plus gravity and motion disagreement (degrees, weighted into px); inf when a
        corner falls behind the camera. All hypotheses in one projection: the per-call overhead, not the
        arithmetic, is what costs."""
        R = np.stack([h.R for h in hyps])  # internal_R_cam (H, 3, 3)
        t = np.stack([h.t for h in hyps])
        p_c = (wp[None, :, :] - t[:, None, :]) @ R  # rows: cam_R_int (wp - t) = (wp - t)^T R
        behind = np.any(p_c[..., 2] <= 0, axis=1)
        px, _ = cv2.projectPoints(p_c.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.camera.K, self.camera.D)
        err2 = np.sum((px.reshape(len(hyps), -1, 2) - ip[None]) ** 2, axis=2)  # (H, N)
        per = np.sqrt(np.mean(err2.reshape(len(hyps), -1, 4), axis=2))  # (H, markers)
        cost = np.median(per, axis=1)
        if up_cam is not None:
            pred = R[:, 2, :]  # R^T e_z for each hypothesis: world up in the camera
            cost = cost + self.config.gravity_weight_px_per_deg * np.degrees(np.arccos(np.clip(pred @ up_cam, -1, 1)))
        if last is not None:
            tr = np.sum(last.R[None] * R, axis=(1, 2))  # trace(last.R^T R_h)
            ang = np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))
            cost = cost + self.config.motion_weight_px_per_deg * np.degrees(ang)
        return np.where(behind, np.inf, cost)

    def _world_corners(self, dets: list[MarkerDetection]) -> tuple[np.ndarray, np.ndarray]:
        wp = np.vstack([self._markers[d.marker_id].apply(marker_corners(d.size_m)) for d in dets])
        ip = np.vstack([d.corners_px for d in dets])
        return wp, ip

    @property
    def velocity_trusted(self) -> bool:
        """False once the state's velocity has disagreed with the camera too often (it is then unused)."""
        return self._velocity_trusted

    def _check_velocity(self, fused: bool) -> None:
        q = self._fused_recent
        q.append(fused)
        if len(q) == q.maxlen and sum(q) < 0.5 * len(q):
            self._velocity_trusted = False

    def _velocity_delta(self, state: TelloState, dt_ns: int) -> tuple[Transform, np.ndarray]:
        """``cam0_T_cam1`` over ``dt_ns`` from the state's velocity, and its 6x6 covariance."""
        cfg = self.config
        return fx.velocity_delta(
            state.velocity_mps,
            dt_ns * 1e-9,
            self.camera.body_T_cam,
            cfg.velocity_sigma_mps,
            cfg.rotation_rate_sigma_radps,
        )

    def _recent(self, stamp_ns: int) -> _Track | None:
        """The last located frame if it is at most ``recent_ns`` old (it then predicts this one)."""
        last = self._last
        return last if last is not None and 0 <= stamp_ns - last.stamp_ns <= self.config.recent_ns else None

    def _predict(self, stamp_ns: int, state: TelloState | None) -> tuple[Transform, np.ndarray] | None:
        """The velocity prediction of this frame's ``internal_T_cam`` and its covariance (6x6, right
        perturbation), from the last pose; None without velocity, a recent pose or a finite covariance."""
        recent = self._recent(stamp_ns)
        if not (self.config.use_velocity and self._velocity_trusted) or state is None or recent is None:
            return None
        dt_ns = stamp_ns - recent.stamp_ns
        if dt_ns == 0 or not np.all(np.isfinite(recent.covariance)):
            return None
        delta, q = self._velocity_delta(state, dt_ns)
        A = adjoint(delta.inverse())
        cov = A @ recent.covariance @ A.T + q
        return recent.internal_T_cam * delta, 0.5 * (cov + cov.T)

    def _fuse(
        self, raw_T_cam: Transform, raw_cov: np.ndarray, prior: tuple[Transform, np.ndarray] | None
    ) -> tuple[Transform, np.ndarray, bool]:
        """The frame's own pose (``raw_T_cam``, covariance ``raw_cov``) fused with the velocity prediction:
        one information-form Kalman update linearised at the frame's pose (right perturbation), and
        whether it was fused. A frame whose innovation exceeds ``motion_gate_chi2`` (a jump the velocity
        did not foresee, a map update that moved it, a velocity that is wrong) is returned as it is, and
        the filter restarts from it."""
        if prior is None or not np.all(np.isfinite(raw_cov)):
            return raw_T_cam, raw_cov, False
        predicted, cov_p = prior
        e0 = _prior_residual(raw_T_cam, predicted)
        J = np.eye(6)
        J[3:, 3:] = predicted.R.T @ raw_T_cam.R
        S = J @ raw_cov @ J.T + cov_p
        if float(e0 @ np.linalg.solve(S, e0)) > self.config.motion_gate_chi2:
            return raw_T_cam, raw_cov, False
        info_p = np.linalg.inv(cov_p)
        H = np.linalg.inv(raw_cov) + J.T @ info_p @ J
        cov = np.linalg.inv(H)
        xi = -cov @ (J.T @ info_p @ e0)
        fused = Transform(raw_T_cam.R @ so3_exp(xi[:3]), raw_T_cam.t + raw_T_cam.R @ xi[3:])
        return fused, 0.5 * (cov + cov.T), True

    def _localise(
        self,
        stamp_ns: int,
        dets: list[MarkerDetection],
        up_cam: np.ndarray | None,
        predicted: Transform | None = None,
    ) -> _Localised | None:
        known = []
        for d in dets:
            if d.marker_id not in self._markers:
                continue
            if self._sizes.get(d.marker_id, d.size_m) != d.size_m:
                self._reject(d.marker_id, "size_mismatch")
                continue
            known.append(d)
        if not known:
            return None
        recent = self._recent(stamp_ns)
        last = None if recent is None else recent.internal_T_cam
        wp, ip = self._world_corners(known)
        start = last if predicted is None else predicted
        # Tracking: a recent pose (moved by the velocity when there is one) that already explains the
        # mapped markers in view is where Gauss-Newton starts; it came from the map, not from one marker's
        # IPPE, so it cannot be a flip. Only otherwise are the per-marker IPPE hypotheses scored (half of
        # an update's time with 6-8 markers in view).
        if start is not None and self._hypothesis_cost(start, wp, ip, None, None) <= self.config.max_reprojection_px:
            internal_T_cam = start
        else:
            hyps = [self._markers[d.marker_id] * c.cam_T_marker.inverse() for d in known for c in d.candidates]
            if start is not None:
                hyps.append(start)
            internal_T_cam = hyps[int(np.argmin(self._hypothesis_costs(hyps, wp, ip, up_cam, last)))]
        used = list(known)
        for attempt in range(3):
            if attempt:
                wp, ip = self._world_corners(used)
            internal_T_cam, cov = self._refine(internal_T_cam, wp, ip, up_cam)
            px = reprojection_px(self.camera, internal_T_cam.inverse(), wp)
            per = np.sqrt(np.mean(np.sum((px - ip) ** 2, axis=1).reshape(-1, 4), axis=1))
            bad = per > self.config.max_reprojection_px
            if not bad.any() or bad.all():
                break
            used = [d for d, b in zip(used, bad, strict=True) if not b]
        if bad.all() or not (np.all(np.isfinite(internal_T_cam.matrix())) and np.all(np.isfinite(cov))):
            return None
        used_ids = {d.marker_id for d in used}
        for d in known:
            if d.marker_id not in used_ids:
                self._reject(d.marker_id, "reprojection")
        rms = float(np.sqrt(np.mean(per**2)))
        if not bad.any():
            self._observe_residuals(float(np.sum((px - ip) ** 2)), px.size - 6)
        return _Localised(internal_T_cam, used, rms, cov)

    @property
    def corner_sigma_px(self) -> float:
        """The corner noise (px, per coordinate) the estimator now weights new corners with."""
        return self._sigma_px

    def _observe_residuals(self, sum_sq_px2: float, dof: int) -> None:
        """Pool one frame's PnP residuals into the corner noise estimate (``adapt_corner_sigma``); only
        frames with no marker beyond ``max_reprojection_px`` come here, so outliers do not inflate it."""
        cfg = self.config
        if not cfg.adapt_corner_sigma or dof <= 0:
            return
        q = self._residuals
        if len(q) == q.maxlen:  # the oldest leaves the window
            self._residual_sq_px2 -= q[0][0]
            self._residual_dof -= q[0][1]
        q.append((sum_sq_px2, dof))
        self._residual_sq_px2 += sum_sq_px2
        self._residual_dof += dof
        if len(q) < min(30, cfg.corner_sigma_window):
            return
        pooled = math.sqrt(max(self._residual_sq_px2, 0.0) / self._residual_dof)
        sigma = min(max(pooled, cfg.corner_sigma_min_px), cfg.corner_sigma_max_px)
        # new noise models only when it has moved: factors of one keyframe share one model
        if abs(sigma - self._sigma_px) > 0.05 * self._sigma_px:
            self._sigma_px = sigma
            self._noise = fx.corner_noise(sigma, cfg.huber_k)

    def _refine(
        self,
        internal_T_cam: Transform,
        wp: np.ndarray,
        ip: np.ndarray,
        up_cam: np.ndarray | None,
        iterations: int = 5,
    ) -> tuple[Transform, np.ndarray]:
        """Motion-only Gauss-Newton (Huber-weighted corners + optional gravity): pose and 6x6 covariance."""
        cfg = self.config
        sigma = self._sigma_px
        T = internal_T_cam
        H = np.eye(6)
        for _ in range(iterations):
            cTw = T.inverse()
            p_c = cTw.apply(wp)
            if np.any(p_c[:, 2] <= 1e-6):
                break
            J, px = _projection_jacobian(self.camera, p_c)
            r = (px - ip).reshape(-1)
            w = np.ones_like(r)
            if cfg.huber_k > 0:
                e = np.linalg.norm((px - ip), axis=1) / sigma
                wc = np.where(e <= cfg.huber_k, 1.0, cfg.huber_k / np.maximum(e, 1e-12))
                w = np.repeat(wc, 2)
            Jw = J * (w / sigma**2)[:, None]
            H = J.T @ Jw
            g = Jw.T @ r
            if up_cam is not None and cfg.use_attitude:
                u = T.R.T @ _EZ
                Jg = np.zeros((3, 6))
                Jg[:, :3] = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
                rg = u - up_cam
                ig = 1.0 / cfg.attitude_sigma_rad**2
                H = H + ig * Jg.T @ Jg
                g = g + ig * Jg.T @ rg
            dx = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
            if not np.all(np.isfinite(dx)):
                break  # a degenerate view (e.g. one marker edge-on): keep the last finite pose
            # Undamped Gauss-Newton can overshoot from a poor hypothesis: cap each step.
            step = max(np.linalg.norm(dx[:3]) / 0.3, np.linalg.norm(dx[3:]) / 0.5, 1.0)
            dx = dx / step
            T = Transform(T.R @ so3_exp(dx[:3]), T.t + T.R @ dx[3:])
            if np.linalg.norm(dx) < 1e-7:
                break
        return T, np.linalg.inv(H + 1e-12 * np.eye(6))

    def _new_markers(
        self, dets: list[MarkerDetection], internal_T_cam: Transform, used: set[int]
    ) -> list[tuple[MarkerDetection, Transform]]:
        # Known markers (anchor, prior map) join the graph once they help localise a frame; unknown
        # ones only while mapping.
        candidates = [
            d
            for d in dets
            if d.marker_id not in self._in_graph
            and ((d.marker_id in used) if d.marker_id in self._markers else self.keep_mapping)
        ]
        covisible = [i for i in used if i in self._markers]
        out = []
        for d in candidates:
            if d.marker_id in self._markers:  # anchor or prior-map marker: its pose is known
                out.append((d, self._markers[d.marker_id]))
                continue
            poses = [internal_T_cam * c.cam_T_marker for c in d.candidates]
            chosen: Transform | None = None
            if self.config.floor:
                tol = math.radians(self.config.floor_tolerance_deg)
                tilts = [math.acos(max(-1.0, min(1.0, float(p.R[:, 2] @ _EZ)))) for p in poses]
                i = int(np.argmin(tilts))
                if tilts[i] <= tol:
                    chosen = poses[i]
                else:
                    self._reject(d.marker_id, "not_on_floor")
            else:
                chosen = self._confirm(d, poses, internal_T_cam, covisible)
            if chosen is not None:
                out.append((d, chosen))
                self._pending.pop(d.marker_id, None)
        return out

    def _structure_deviation(self, internal_T_marker: Transform, covisible: list[int]) -> float:
        """Radians from the candidate's normal to the nearest plausible one: a co-visible mapped marker's
        normal (markers share floors and walls), world up (floor) or horizontal (wall)."""
        n = internal_T_marker.R[:, 2]
        devs = [math.acos(max(-1.0, min(1.0, float(n @ self._markers[i].R[:, 2])))) for i in covisible]
        tilt = math.acos(max(-1.0, min(1.0, float(n @ _EZ))))
        devs += [tilt, abs(tilt - math.pi / 2)]
        return min(devs)

    def _clear_in_one_view(self, poses: list[Transform], errs: list[float], covisible: list[int]) -> int | None:
        """The candidate one view settles, or None. Clear by reprojection (the rival fits ``single_view_ratio``
        times worse and above the noise), or by structure (it lies in a known plane / the gravity axes while
        the rival does not) unless reprojection contradicts it; a scoring of evidence, never a rule that
        every marker is on the floor."""
        cfg = self.config
        lo = int(np.argmin(errs))
        if errs[1 - lo] > cfg.single_view_ratio * max(errs[lo], self._sigma_px / 4):
            return lo
        devs = [self._structure_deviation(p, covisible) for p in poses]
        s = int(np.argmin(devs))
        if (
            devs[s] < math.radians(cfg.structure_agree_deg)
            and devs[1 - s] > math.radians(cfg.structure_reject_deg)
            and errs[s] <= cfg.ambiguity_ratio * max(errs[1 - s], self._sigma_px / 4)
        ):
            return s
        return None

    def _confirm(
        self, d: MarkerDetection, poses: list[Transform], internal_T_cam: Transform, covisible: list[int]
    ) -> Transform | None:
        """The new marker's ``internal_T_marker`` once a candidate is confirmed across views, else None."""
        cfg = self.config
        errs = [c.reprojection_error_px for c in d.candidates]
        keep = [j for j, e in enumerate(errs) if j == 0 or e <= cfg.max_reprojection_px]
        poses, errs = [poses[j] for j in keep], [errs[j] for j in keep]
        tol_rad = math.radians(cfg.confirm_angle_deg)
        if len(poses) == 1 or poses[0].angle_to(poses[1]) < tol_rad:
            return poses[0]  # no real ambiguity
        clear = self._clear_in_one_view(poses, errs, covisible)
        if clear is not None:
            return poses[clear]
        range_m = float(np.linalg.norm(poses[0].t - internal_T_cam.t))
        pend = self._pending.setdefault(d.marker_id, _Pending())

        def match(T: Transform, v: _View) -> int | None:
            tol_m = max(0.03, cfg.confirm_distance_frac * max(range_m, v.range_m))
            for j, q in enumerate(v.poses):
                if T.angle_to(q) < tol_rad and float(np.linalg.norm(T.t - q.t)) < tol_m:
                    return j
            return None

        matches = [[match(T, v) for v in pend.views] for T in poses]
        agree = [{k for k, j in enumerate(m) if j is not None} for m in matches]
        best = max(range(2), key=lambda j: (len(agree[j]), -errs[j]))
        rival = 1 - best
        earlier = list(pend.views)
        pend.views.append(_View(poses, errs, range_m, len(self._frames) - 1, d, tuple(covisible)))
        if len(pend.views) > cfg.confirm_max_views:
            pend.views.pop(0)
        if len(agree[best]) < cfg.confirm_views - 1:
            self._reject(d.marker_id, "waiting_for_views")
            return None
        if len(agree[best]) >= len(agree[rival]) + 2:
            return poses[best]  # the rival moved with the viewpoint
        if len(pend.views) < cfg.confirm_max_views:
            # both still fit every view: a small viewpoint change moves the wrong one little, wait
            self._reject(d.marker_id, "waiting_for_views")
            return None
        # A hovering camera never tells them apart: the summed reprojection errors decide (the wrong
        # solution fits systematically worse).
        sums = [
            errs[c] + sum(v.errs[j] for v, j in zip(earlier, matches[c], strict=True) if j is not None)
            for c in range(2)
        ]
        lo = int(np.argmin(sums))
        if len(agree[lo]) >= cfg.confirm_views - 1 and sums[1 - lo] > cfg.ambiguity_ratio * max(sums[lo], 1e-3):
            return poses[lo]
        self._reject(d.marker_id, "ambiguous_flip")
        return None

    @property
    def pending_ids(self) -> tuple[int, ...]:
        """Markers seen but not yet mapped (their IPPE candidate is not confirmed)."""
        return tuple(sorted(self._pending))

    def resolve_pending(self) -> tuple[int, ...]:
        """Map every pending marker from the evidence there is: for input that will bring no further
        view (a single photo). Per marker, its latest view's candidate that structure settles (see
        ``_clear_in_one_view``), else the one with the lower reprojection error, enters, observed by that
        view's keyframe (or a new one). Returns the ids added."""
        added = []
        for i in sorted(self._pending):
            pend = self._pending[i]
            if not pend.views or pend.views[-1].detection is None:
                continue
            v = pend.views[-1]
            rec = self._frames[v.frame_index]
            if rec.internal_T_cam is None:
                continue
            clear = self._clear_in_one_view(v.poses, v.errs, list(v.covisible))
            chosen = v.poses[int(np.argmin(v.errs)) if clear is None else clear]
            if rec.keyframe_index is not None:
                self._observe_in_keyframe(rec.keyframe_index, v.detection, chosen)
            else:
                ids = set(rec.used_ids) & self._in_graph
                used = [d for d in rec.detections.detections if d.marker_id in ids]
                self._add_keyframe(rec.internal_T_cam, used, [(v.detection, chosen)], rec.state)
                rec.keyframe_index = len(self._keyframes) - 1
            rec.used_gens[i] = self._gen.get(i, 0)
            added.append(i)
        for i in added:
            self._pending.pop(i, None)
        return tuple(added)

    def _observe_in_keyframe(self, k: int, d: MarkerDetection, internal_T_marker: Transform) -> None:
        """Add a new marker observed by existing keyframe k (its corners as factors on C(k))."""
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        self._add_marker_to_graph(graph, values, d.marker_id, d.size_m, internal_T_marker)
        n0 = graph.size()
        gen = self._gen.get(d.marker_id, 0)
        fx.add_corner_factors(
            graph, fx.C(k), d.marker_id, self._gcam.measurements(d.corners_px), self._gcam.K, self._noise, gen
        )
        result = self._isam.update(graph, values)
        indices = list(result.getNewFactorsIndices())
        self._marker_factors.setdefault(d.marker_id, []).extend(indices[n0:])
        self._markers[d.marker_id] = fx.from_pose3(self._isam.calculateEstimatePose3(self._mkey(d.marker_id))).inverse()
        self._kf_of_marker.setdefault(d.marker_id, []).append(k)
        self._keyframes[k].ids = self._keyframes[k].ids | {d.marker_id}
        self._map_version += 1
        self._map_cache = None

    def _check_keyframe_residuals(
        self,
        stamp_ns: int,
        k: int,
        used: list[MarkerDetection],
        new: list[tuple[MarkerDetection, Transform]],
    ) -> None:
        """After keyframe k's update: a marker whose corners it reprojects worse than
        ``max_reprojection_px`` while the other markers fit is a flip that got in; re-initialise it now."""
        observed = {d.marker_id: d for d in used} | {d.marker_id: d for d, _ in new}
        if len(observed) < 2:
            return
        cam_T_int = fx.from_pose3(self._isam.calculateEstimatePose3(fx.C(k))).inverse()
        rms: dict[int, float] = {}
        for i, d in observed.items():
            wp = (
                fx.from_pose3(self._isam.calculateEstimatePose3(self._mkey(i)))
                .inverse()
                .apply(marker_corners(d.size_m))
            )
            rms[i] = marker_rms_px(self.camera, cam_T_int, wp, d.corners_px)
        thr = self.config.max_reprojection_px
        good = [i for i, r in rms.items() if r <= thr]
        if not good:
            return
        for i, r in rms.items():
            if r > thr and i != self._anchor_id and i not in self._prior_cov and i in self._in_graph:
                self._reinitialise(stamp_ns, i)

    def _check_suspects(self, stamp_ns: int, dets: list[MarkerDetection], used: set[int]) -> None:
        """Count consecutive frames each mapped marker fails reprojection; re-initialise persistent ones."""
        for d in dets:
            i = d.marker_id
            if i not in self._in_graph:
                continue
            if i in used:
                self._bad_streak[i] = 0
                continue
            n = self._bad_streak.get(i, 0) + 1
            self._bad_streak[i] = n
            if n >= self.config.suspect_frames and i != self._anchor_id and i not in self._prior_cov:
                self._reinitialise(stamp_ns, i)

    def _reinitialise(self, stamp_ns: int, marker_id: int) -> None:
        """Drop a mapped marker's corner factors; it re-enters (new keys) through confirmation."""
        gen = self._gen.get(marker_id, 0)
        graph = gtsam.NonlinearFactorGraph()
        weak = gtsam.noiseModel.Isotropic.Sigma(6, 1.0)
        # Its old variables and the keyframes that saw it must stay determined once the factors go.
        old = fx.M(marker_id, gen)
        graph.add(gtsam.PriorFactorPose3(old, self._isam.calculateEstimatePose3(old), weak))
        for k in self._kf_of_marker.get(marker_id, ()):
            graph.add(gtsam.PriorFactorPose3(fx.C(k), self._isam.calculateEstimatePose3(fx.C(k)), weak))
        self._isam.update(graph, gtsam.Values(), self._marker_factors.pop(marker_id, []))
        self._gen[marker_id] = gen + 1
        self._in_graph.discard(marker_id)
        self._markers.pop(marker_id, None)
        self._kf_of_marker.pop(marker_id, None)
        self._pending.pop(marker_id, None)
        self._bad_streak.pop(marker_id, None)
        self._reject(marker_id, "suspect_flip")
        self._reinitialised.append((stamp_ns, marker_id))
        for kf in self._keyframes:
            kf.ids = kf.ids - {marker_id}
        self._map_version += 1
        self._map_cache = None

    def _needs_keyframe(self, internal_T_cam: Transform, ids: set[int]) -> bool:
        if not ids:
            return False
        pos = internal_T_cam.t
        axis = internal_T_cam.R[:, 2]
        cos_thr = math.cos(math.radians(self.config.keyframe_rotation_deg))
        first = min(ids, key=lambda i: len(self._kf_of_marker.get(i, ())))
        for k in self._kf_of_marker.get(first, ()):
            kf = self._keyframes[k]
            if (
                np.linalg.norm(kf.position - pos) <= self.config.keyframe_translation_m
                and float(kf.axis @ axis) >= cos_thr
                and ids <= kf.ids
            ):
                return False
        return True

    def _add_keyframe(
        self,
        internal_T_cam: Transform,
        used: list[MarkerDetection],
        new: list[tuple[MarkerDetection, Transform]],
        state: TelloState | None,
    ) -> tuple[Transform, np.ndarray]:
        k = len(self._keyframes)
        key = fx.C(k)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        values.insert(key, fx.to_pose3(internal_T_cam))
        for d, internal_T_marker in new:
            self._add_marker_to_graph(graph, values, d.marker_id, d.size_m, internal_T_marker)
        observed = list(used) + [d for d, _ in new if d.marker_id not in {u.marker_id for u in used}]
        spans = self._add_observations(graph, key, observed)
        self._state_factors(graph, key, state)
        result = self._isam.update(graph, values)
        indices = list(result.getNewFactorsIndices())
        for i, a, b in spans:
            self._marker_factors.setdefault(i, []).extend(indices[a:b])
        est = self._isam.calculateEstimatePose3(key)
        internal_T_cam = fx.from_pose3(est)
        ids = frozenset(d.marker_id for d in observed)
        for i in ids:
            self._markers[i] = fx.from_pose3(self._isam.calculateEstimatePose3(self._mkey(i))).inverse()
            self._kf_of_marker.setdefault(i, []).append(k)
        self._keyframes.append(_Keyframe(internal_T_cam.t.copy(), internal_T_cam.R[:, 2].copy(), ids))
        self._map_version += 1
        self._map_cache = None
        cov = np.asarray(self._isam.marginalCovariance(key))
        return internal_T_cam, cov

    def _add_observations(
        self, graph: gtsam.NonlinearFactorGraph, key: int, dets: list[MarkerDetection]
    ) -> list[tuple[int, int, int]]:
        """Corner factors of ``dets`` seen from camera node ``key``; (marker_id, first, end) per marker
        as positions in ``graph``, so the caller can find a marker's factors again."""
        spans = []
        for d in dets:
            n0 = graph.size()
            fx.add_corner_factors(
                graph,
                key,
                d.marker_id,
                self._gcam.measurements(d.corners_px),
                self._gcam.K,
                self._noise,
                self._gen.get(d.marker_id, 0),
            )
            spans.append((d.marker_id, n0, graph.size()))
        return spans

    def _mkey(self, marker_id: int) -> int:
        return fx.M(marker_id, self._gen.get(marker_id, 0))

    def _add_marker_to_graph(
        self,
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        marker_id: int,
        size_m: float,
        internal_T_marker: Transform,
    ) -> None:
        cfg = self.config
        gen = self._gen.get(marker_id, 0)
        fx.add_marker_variables(graph, values, marker_id, size_m, internal_T_marker, gen)
        if self.prior_map is not None and marker_id in self._prior_cov:
            cov = fx.marker_inverse_covariance(internal_T_marker, self._prior_cov[marker_id]) + 1e-10 * np.eye(6)
            graph.add(
                gtsam.PriorFactorPose3(
                    fx.M(marker_id, gen),
                    fx.to_pose3(internal_T_marker.inverse()),
                    gtsam.noiseModel.Gaussian.Covariance(cov),
                )
            )
        elif marker_id == self._anchor_id:
            s = cfg.anchor_sigma
            graph.add(
                gtsam.PriorFactorPose3(
                    fx.M(marker_id, gen),
                    fx.to_pose3(internal_T_marker.inverse()),
                    gtsam.noiseModel.Isotropic.Sigma(6, s),
                )
            )
        if cfg.floor and marker_id != self._anchor_id:
            fx.floor_factors(graph, marker_id, self._internal_floor_z(), cfg.floor_sigma_rad, cfg.floor_sigma_m, gen)
        self._in_graph.add(marker_id)
        self._sizes[marker_id] = size_m

    def _internal_floor_z(self) -> float:
        # The anchor is a floor marker when ``floor`` is set: in its frame the floor is z = 0, unless
        # it is the origin itself or a prior map fixes the world, where the world's floor_z_m holds.
        if self.prior_map is not None or self._anchor_id == self.config.origin_id:
            return self.config.floor_z_m
        return 0.0

    def _state_factors(self, graph: gtsam.NonlinearFactorGraph, key: int, state: TelloState | None) -> None:
        cfg = self.config
        if state is None:
            return
        if cfg.use_attitude:
            graph.add(
                fx.attitude_factor(
                    key, fx.up_in_cam(state.roll_rad, state.pitch_rad, self.camera.body_T_cam), cfg.attitude_sigma_rad
                )
            )
        if cfg.use_tof and state.tof_m > 0:
            world_R_body = Transform.from_rpy(state.roll_rad, state.pitch_rad, 0.0).R
            body_z = self._internal_floor_z() + state.tof_m * float(world_R_body[2, 2])
            cam_z = body_z + float((world_R_body @ self.camera.body_T_cam.t)[2])
            graph.add(fx.height_factor(key, cam_z, cfg.tof_sigma_m))

    # ---------------------------------------------------------------------------------------------
    def current_map(self) -> MapEstimate:
        """The marker map in ``world`` with 6x6 covariances (cached until the map changes)."""
        if self._map_cache is not None:
            return self._map_cache
        W = self.world_T_internal()
        est: list[MarkerEstimate] = []
        for i in sorted(self._markers):
            if i in self._in_graph:
                mTw = fx.from_pose3(self._isam.calculateEstimatePose3(self._mkey(i)))
                self._markers[i] = mTw.inverse()
                cov = fx.marker_covariance_from_inverse(mTw, np.asarray(self._isam.marginalCovariance(self._mkey(i))))
            elif i in self._prior_cov:
                cov = self._prior_cov[i]
            else:
                continue
            est.append(MarkerEstimate(i, self._sizes[i], W * self._markers[i], cov))
        self._map_cache = MapEstimate(
            origin_id=self.config.origin_id,
            dictionary=self.prior_map.dictionary if self.prior_map is not None else self.config.dictionary,
            markers=tuple(est),
            version=self._map_version,
            anchored_at_origin=self.anchored_at_origin(),
        )
        return self._map_cache

    # ---------------------------------------------------------------------------------------------
    def batch_optimize(
        self, max_iterations: int = 100, covariances: bool = True, frame_covariances: bool = True
    ) -> tuple[MapEstimate, list[PoseEstimate]]:
        """Levenberg-Marquardt over every localised frame and every mapped marker, from the incremental
        solution. Returns the map and one PoseEstimate per localised frame (in input order).

        ``frame_covariances=False`` leaves the frames' covariances NaN: each costs a marginal of the full
        graph (milliseconds apiece), which dominates a long flight's build, and a trajectory file does
        not carry them. Marker covariances (``covariances``) are few and always worth computing."""
        if not self._in_graph:
            raise EstimatorError("batch_optimize: no marker has been mapped yet")
        cfg = self.config
        self.current_map()  # refreshes the graph-frame marker cache
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        chosen: list[tuple[int, _Frame, list[MarkerDetection]]] = []
        for n, rec in enumerate(self._frames):
            if rec.internal_T_cam is None:
                continue
            # A use of the marker as it now is counts; a use of an earlier (flipped, re-initialised)
            # generation, and a detection not used online (the marker was not mapped yet), are checked
            # against the final map first.
            current = {i for i, g in rec.used_gens.items() if self._gen.get(i, 0) == g and i in self._in_graph}
            maybe = [d for d in rec.detections.detections if d.marker_id in self._in_graph - current]
            obs = [d for d in rec.detections.detections if d.marker_id in current]
            if maybe:
                obs += [d for d in maybe if self._consistent(rec, d, current)]
            if obs:
                chosen.append((n, rec, obs))
        # a marker no kept frame observes would be undetermined: it stays out of the batch map
        seen = {d.marker_id for _, _, obs in chosen for d in obs}
        for i in sorted(seen | ({self._anchor_id} & self._in_graph)):
            self._add_marker_to_graph(graph, values, i, self._sizes[i], self._markers[i])
        frames: list[tuple[int, _Frame]] = []
        in_batch: set[int] = set()
        for n, rec, obs in chosen:
            key = fx.F(n)
            values.insert(key, fx.to_pose3(rec.internal_T_cam))
            self._add_observations(graph, key, obs)
            # the velocity links the frames the online filter fused (a velocity it gated out as
            # contradicting the corners is not trusted here either)
            if self._velocity_trusted and rec.motion_from in in_batch and rec.state is not None:
                n0 = rec.motion_from
                dt_ns = rec.detections.stamp_ns - self._frames[n0].detections.stamp_ns
                delta, q = self._velocity_delta(rec.state, dt_ns)
                graph.add(fx.motion_factor(fx.F(n0), key, delta, q))
            in_batch.add(n)
            if rec.keyframe_index is not None:
                # consecutive readings share the whole-degree rounding and the IMU's bias: one per
                # keyframe, as online, rather than 30 a second counted as independent
                self._state_factors(graph, key, rec.state)
            frames.append((n, rec))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        marg = gtsam.Marginals(graph, result) if covariances else None
        internal_markers = {
            i: fx.from_pose3(result.atPose3(self._mkey(i))).inverse() for i in self._in_graph if i in seen
        }
        W = self._world_T_internal_from(internal_markers)
        markers = []
        for i in sorted(internal_markers):
            mTw = internal_markers[i].inverse()
            cov = (
                fx.marker_covariance_from_inverse(mTw, marg.marginalCovariance(self._mkey(i)))
                if marg
                else np.full((6, 6), np.nan)
            )
            markers.append(MarkerEstimate(i, self._sizes[i], W * internal_markers[i], cov))
        A = adjoint(self.camera.body_T_cam)
        cam_T_body = self.camera.body_T_cam.inverse()
        poses = []
        for n, rec in frames:
            iTc = fx.from_pose3(result.atPose3(fx.F(n)))
            cov = (
                np.asarray(marg.marginalCovariance(fx.F(n)))
                if marg is not None and frame_covariances
                else np.full((6, 6), np.nan)
            )
            wTc = W * iTc
            poses.append(
                PoseEstimate(
                    rec.detections.stamp_ns, wTc * cam_T_body, wTc, A @ cov @ A.T, cov, tuple(sorted(rec.used_ids))
                )
            )
        m = MapEstimate(
            origin_id=cfg.origin_id,
            dictionary=self.prior_map.dictionary if self.prior_map is not None else cfg.dictionary,
            markers=tuple(markers),
            version=self._map_version,
            anchored_at_origin=self.anchored_at_origin(),
        )
        return m, poses

    def _consistent(self, rec: _Frame, d: MarkerDetection, current: set[int]) -> bool:
        """Whether a detection fits the final map, seen from the frame located again in the final map by
        the markers it used that are still current (the map has moved since the frame was seen, by a
        loop closure say, so the frame's online pose alone would misjudge it)."""
        assert rec.internal_T_cam is not None
        internal_T_cam = rec.internal_T_cam
        others = [x for x in rec.detections.detections if x.marker_id in current and x.marker_id != d.marker_id]
        if others:
            wp, ip = self._world_corners(others)
            internal_T_cam, _ = self._refine(internal_T_cam, wp, ip, self._up_cam(rec.state))
        wp = self._markers[d.marker_id].apply(marker_corners(d.size_m))
        rms = marker_rms_px(self.camera, internal_T_cam.inverse(), wp, d.corners_px)
        return rms <= self.config.max_reprojection_px

    def _world_T_internal_from(self, internal_markers: dict[int, Transform]) -> Transform:
        if self.prior_map is not None or self._anchor_id in (None, self.config.origin_id):
            return Transform.identity()
        origin = internal_markers.get(self.config.origin_id)
        return Transform.identity() if origin is None else self._mount * origin.inverse()
