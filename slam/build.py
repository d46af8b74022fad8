"""Offline map building: frames of an input -> marker map + camera trajectory + a summary. Pure core.

:func:`build_map` runs every input through the live service's pipeline (``slam.pipeline.SlamPipeline``:
the detector on images, a CSV's detections as they are, the estimator frame by frame with the latest
Tello state), and finishes with the chosen method:

* ``isam2``: the incremental solution as it stood after each frame (what a live run would have seen);
* ``batch`` (default): Levenberg-Marquardt over the full graph — every localised frame a node —
  started from the incremental solution (``MarkerSlam.batch_optimize``);
* ``chain``: ``slam.chain.ChainSlam``, the thesis's marker-to-marker chain (same interface; its origin is
  the first marker it sees, and it has no batch step).

Frames: the map is in ``world`` (the origin marker's, see ``slam.estimator``); the trajectory holds
``world_T_cam`` (and ``world_T_body``) per localised frame. No I/O here: :func:`tum_text` formats text,
``slam.cli`` writes files and draws the progress bar.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from slam.config import EstimatorConfig
from slam.detect import DetectorConfig
from slam.inputs import InputFrame
from slam.pipeline import SlamPipeline
from slam.types import FrameDetections, MapEstimate, PoseEstimate
from tellonav.camera import CameraModel, check_image_size
from tellonav.errors import ConfigError, EstimatorError, InputError, failure_reason
from tellonav.markers import check_dictionary, marker_corners

METHODS = ("isam2", "batch", "chain")
MOUNTS = ("floor", "wall")
_ESTIMATOR_SETTINGS = (
    "origin_id", "origin_mount", "dictionary", "floor", "floor_z_m", "use_velocity", "use_heading", "use_tof",
    "coast_max_ns",
)


@dataclass(frozen=True)
class BuildConfig:
    """What to build. Sizes in metres; ``fps`` only stamps inputs that carry no time (images, videos)."""

    dictionary: str = "DICT_7X7_100"
    marker_size_m: float = 0.0957
    marker_sizes_m: Mapping[int, float] = field(default_factory=dict)
    fps: float = 30.0
    origin_id: int = 1
    origin_mount: str = "floor"
    method: str = "batch"
    floor: bool = False
    floor_z_m: float = 0.0
    use_velocity: bool = True  # the state's velocity as a motion model (when the input has state)
    use_heading: bool = True  # the state's yaw as the keyframes' heading reference
    use_tof: bool = False  # the state's ToF range as the camera's height above the floor
    coast_max_ns: int = EstimatorConfig.coast_max_ns  # dead reckoning across gaps without markers; 0: off
    border_margin: float = DetectorConfig.border_fraction  # the border rule's, of width/height; 0: off

    def __post_init__(self) -> None:
        check_dictionary(self.dictionary)
        if not self.marker_size_m > 0 or not math.isfinite(self.marker_size_m):
            raise ConfigError(f"marker size must be > 0 m, got {self.marker_size_m}")
        for mid, s in self.marker_sizes_m.items():
            if not s > 0:
                raise ConfigError(f"marker size of id {mid} must be > 0 m, got {s}")
        if not self.fps > 0:
            raise ConfigError(f"fps must be > 0, got {self.fps}")
        if self.origin_id < 0:
            raise ConfigError(f"origin id must be >= 0, got {self.origin_id}")
        if self.origin_mount not in MOUNTS:
            raise ConfigError(f"origin mount must be one of {', '.join(MOUNTS)}, got {self.origin_mount!r}")
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        object.__setattr__(self, "marker_sizes_m", dict(self.marker_sizes_m))
        self.detector_config()  # the detector checks its own settings (the border margin's range)

    def detector_config(self) -> DetectorConfig:
        return DetectorConfig(
            dictionary=self.dictionary,
            marker_size_m=self.marker_size_m,
            sizes_m=self.marker_sizes_m,
            border_fraction=self.border_margin,
        )

    def estimator_config(self) -> EstimatorConfig:
        """The estimator's defaults, with the settings map build shares with it (same names)."""
        return EstimatorConfig(**{name: getattr(self, name) for name in _ESTIMATOR_SETTINGS})


@dataclass(frozen=True)
class BuildSummary:
    """What happened. Counts of frames (pictures or detection sets), per-id counts of detections."""

    method: str
    frames_total: int
    frames_with_markers: int
    frames_no_marker: int
    frames_used: int  # frames with a pose in the trajectory
    frames_not_localised: int  # markers in view but no pose (not anchored yet, ambiguous, inconsistent)
    state_packets: int
    detections: Mapping[int, int]  # id -> detections kept by the detector
    detections_unused: Mapping[int, int]  # id -> detections the estimator did not use (e.g. flip rejection)
    rejected_near_border: Mapping[int, int]  # id -> dropped by the detector's border rule
    rejected_by_estimator: Mapping[int, Mapping[str, int]]  # id -> reason (REJECTION_REASONS) -> frames
    marker_position_sigma_m: Mapping[int, float]
    reprojection_rms_px: float  # over every corner used, against the final map and trajectory
    reprojection_max_px: float
    anchored_at_origin: bool
    corner_sigma_px: float | None = None  # the corner noise the estimator settled on (isam2/batch)
    velocity_trusted: bool | None = None  # False: the state's velocity disagreed with the camera; None: no use
    border_margin: float = DetectorConfig.border_fraction  # the border rule's, of the image's width/height

    def lines(self) -> list[str]:
        """A human-readable report, one line each."""
        out = [
            f"method: {self.method}",
            f"frames: {self.frames_total} total, {self.frames_used} used, {self.frames_no_marker} with no marker, "
            f"{self.frames_not_localised} with markers but not localised",
            f"markers: {len(self.marker_position_sigma_m)} mapped"
            + ("" if self.anchored_at_origin else " (origin never seen: anchored at the first marker)"),
            f"reprojection: RMS {self.reprojection_rms_px:.3f} px, max {self.reprojection_max_px:.3f} px",
        ]
        if self.corner_sigma_px is not None:
            out.append(f"corner noise (estimated from the residuals): {self.corner_sigma_px:.2f} px")
        if self.state_packets:
            out.append(f"state packets: {self.state_packets}")
        if self.velocity_trusted is False:
            out.append(
                "velocity: the state's velocity disagreed with the camera and was not used "
                "(check the driver's velocity convention, or pass --no-velocity)"
            )
        for mid, sigma in sorted(self.marker_position_sigma_m.items()):
            n = self.detections.get(mid, 0)
            out.append(f"  marker {mid}: {n} detections, position sigma {sigma * 1000:.2f} mm")
        unmapped = sorted(set(self.detections) - set(self.marker_position_sigma_m))
        if unmapped:
            out.append("not mapped (seen but never accepted): " + ", ".join(map(str, unmapped)))
        if self.rejected_near_border:
            items = ", ".join(f"{k}: {v}" for k, v in sorted(self.rejected_near_border.items()))
            # a single photo loses such a marker for good: say how to keep it
            out.append(
                f"rejected by the border rule (id: detections): {items} (a corner within "
                f"{self.border_margin * 100:g} % of the image's edge; --border-margin 0 keeps them)"
            )
        if self.detections_unused:
            items = ", ".join(f"{k}: {v}" for k, v in sorted(self.detections_unused.items()))
            out.append(f"detections left out by the estimator (ambiguous pose / flip, inconsistent) (id: n): {items}")
        for mid, reasons in sorted(self.rejected_by_estimator.items()):
            items = ", ".join(f"{r}: {n}" for r, n in sorted(reasons.items()))
            out.append(f"rejected by the estimator, marker {mid} (reason: frames): {items}")
        return out


@dataclass(frozen=True, eq=False)
class BuildResult:
    map: MapEstimate
    trajectory: tuple[PoseEstimate, ...]
    summary: BuildSummary
    observations: Mapping[int, int]  # id -> frames of the trajectory that used it
    neighbours: Mapping[int, frozenset[int]]  # id -> ids used together with it in some frame


def build_map(
    frames: Iterable[InputFrame],
    camera: CameraModel,
    config: BuildConfig,
    progress: Callable[[int], None] | None = None,
) -> BuildResult:
    """Run detection + estimation over ``frames`` through ``SlamPipeline``; ``progress(n)`` after each
    picture/detection set.

    Raises EstimatorError when no marker is found at all, or none could be mapped.
    """
    method = "chain" if config.method == "chain" else "isam2"
    pipeline = SlamPipeline(
        camera, config.detector_config(), config.estimator_config(), method, recover=False, maps=False
    )
    state_packets = 0
    n_frames = 0
    per_frame: list[FrameDetections] = []
    online: list[PoseEstimate] = []
    seen: Counter[int] = Counter()
    border: Counter[int] = Counter()
    for item in frames:
        if item.state is not None:
            state_packets += 1
        if item.image is not None and item.detections is None:
            camera = check_image_size(camera, item.image)
        try:
            step = pipeline.step(item)
        except RuntimeError as e:  # gtsam's (e.g. an indeterminate system): say where, not just what
            raise EstimatorError(
                f"the estimator failed on frame {n_frames + 1} (stamp {item.stamp_ns} ns): {failure_reason(e)}"
            ) from e
        if step is None:
            continue
        n_frames += 1
        per_frame.append(step.detections)
        seen.update(step.detections.ids)
        border.update(step.detections.rejected_near_border)
        if step.estimate is not None:
            online.append(step.estimate)
        if progress is not None:
            progress(n_frames)
    estimator = pipeline.estimator
    if n_frames == 1:
        # a single picture: no further view will ever confirm a pending marker, so map it from this one
        estimator.resolve_pending()
    if n_frames == 0:
        raise InputError("the input has no pictures or detections")
    if not seen:
        rej = f" ({sum(border.values())} detections were dropped by the border rule)" if border else ""
        raise EstimatorError(f"no {config.dictionary} marker found in {n_frames} frames{rej}")
    method_used = config.method
    if config.method != "batch":
        map_estimate = pipeline.current_map()
        trajectory = online
    else:
        try:
            map_estimate, trajectory = pipeline.batch_optimize(frame_covariances=False)  # TUM has none
        except (EstimatorError, RuntimeError) as e:
            if not online:
                raise EstimatorError(f"the batch optimisation failed: {failure_reason(e)}") from e
            # the incremental solution stands; the summary says which method produced it
            map_estimate, trajectory = pipeline.current_map(), online
            method_used = f"isam2 (the batch optimisation failed: {failure_reason(e)})"
    if not map_estimate.markers:
        raise EstimatorError(
            f"markers were seen ({', '.join(map(str, sorted(seen)))}) but none could be mapped "
            "(every view ambiguous or inconsistent)"
        )
    rejections: dict[int, dict[str, int]] = defaultdict(dict)
    for (mid, reason), n in sorted(estimator.rejections.items()):
        rejections[mid][reason] = n
    result = _summarise(
        method_used, camera, map_estimate, list(trajectory), per_frame, seen, border, state_packets, dict(rejections)
    )
    trusted = estimator.velocity_trusted if (config.use_velocity and state_packets) else None
    summary = replace(
        result.summary,
        corner_sigma_px=estimator.corner_sigma_px,
        velocity_trusted=trusted,
        border_margin=config.border_margin,
    )
    return replace(result, summary=summary)


def _summarise(
    method: str,
    camera: CameraModel,
    map_estimate: MapEstimate,
    trajectory: list[PoseEstimate],
    per_frame: list[FrameDetections],
    seen: Counter[int],
    border: Counter[int],
    state_packets: int,
    rejections: Mapping[int, Mapping[str, int]] | None = None,
) -> BuildResult:
    by_stamp = {f.stamp_ns: f for f in per_frame}
    mapped = {m.marker_id: m for m in map_estimate.markers}
    used_counts: Counter[int] = Counter()
    neighbours: dict[int, set[int]] = defaultdict(set)
    residuals: list[np.ndarray] = []
    for pose in trajectory:
        frame = by_stamp.get(pose.stamp_ns)
        if frame is None:
            continue
        used = [i for i in pose.markers_seen if i in mapped]
        used_counts.update(used)
        for i in used:
            neighbours[i].update(j for j in used if j != i)
        cam_T_world = pose.world_T_cam.inverse()
        for d in frame.detections:
            if d.marker_id not in used:
                continue
            m = mapped[d.marker_id]
            p_cam = cam_T_world.apply(m.world_T_marker.apply(marker_corners(m.size_m)))
            if np.any(p_cam[:, 2] <= 0):
                continue
            residuals.append(camera.project(p_cam) - d.corners_px)
    if residuals:
        r = np.linalg.norm(np.concatenate(residuals), axis=1)
        rms, worst = float(np.sqrt(np.mean(r**2))), float(r.max())
    else:
        rms = worst = float("nan")
    unused = Counter({i: seen[i] - used_counts.get(i, 0) for i in seen})
    unused = Counter({i: n for i, n in unused.items() if n > 0})
    with_markers = sum(1 for f in per_frame if f.detections)
    summary = BuildSummary(
        method=method,
        frames_total=len(per_frame),
        frames_with_markers=with_markers,
        frames_no_marker=len(per_frame) - with_markers,
        frames_used=len(trajectory),
        frames_not_localised=max(with_markers - len(trajectory), 0),
        state_packets=state_packets,
        detections=dict(seen),
        detections_unused=dict(unused),
        rejected_near_border=dict(border),
        rejected_by_estimator=dict(rejections or {}),
        marker_position_sigma_m={m.marker_id: m.position_sigma_m for m in map_estimate.markers},
        reprojection_rms_px=rms,
        reprojection_max_px=worst,
        anchored_at_origin=map_estimate.anchored_at_origin,
    )
    return BuildResult(
        map=map_estimate,
        trajectory=tuple(trajectory),
        summary=summary,
        observations=dict(used_counts),
        neighbours={i: frozenset(s) for i, s in neighbours.items()},
    )


def format_stamp_s(stamp_ns: int) -> str:
    """Integer ns -> seconds with 9 decimals, exactly (no float rounding)."""
    sign = "-" if stamp_ns < 0 else ""
    s, ns = divmod(abs(int(stamp_ns)), 1_000_000_000)
    return f"{sign}{s}.{ns:09d}"


def tum_text(trajectory: Iterable[PoseEstimate]) -> str:
    """TUM lines ``stamp_s tx ty tz qx qy qz qw`` of ``world_T_cam``, one per pose, in stamp order."""
    lines = []
    for p in sorted(trajectory, key=lambda p: p.stamp_ns):
        t = p.world_T_cam.t
        q = p.world_T_cam.quat_xyzw()
        lines.append(
            f"{format_stamp_s(p.stamp_ns)} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"
        )
    return "\n".join(lines) + ("\n" if lines else "")
