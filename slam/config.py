"""The estimator's settings and the reasons it gives for leaving a detection out. Pure values.

Pixels, metres, radians (``_deg`` where a name says so), integer nanoseconds. Each setting's comment
says what it is for; the part of the estimator that uses it (``slam.localise``, ``slam.confirm``,
``slam.motion``, ``slam.corner_noise``, ``slam.graph``) says how.
"""

from __future__ import annotations

from dataclasses import dataclass

from slam.types import MapEstimate
from tellonav.errors import ConfigError

REJECTION_REASONS: dict[str, str] = {
    "waiting_for_views": "new marker held back: its IPPE candidate is not yet confirmed by enough views",
    "ambiguous_flip": "new marker held back: enough views, but both IPPE candidates still fit them",
    "not_on_floor": "new marker held back (floor): neither IPPE candidate lies flat on the floor",
    "edge_on": "new marker held back: no IPPE candidate fits its corners in front of the camera (seen edge-on)",
    "reprojection": "mapped marker left out of a frame: PnP reprojection above max_reprojection_px",
    "size_mismatch": "detection's marker size differs from the mapped marker's",
    "suspect_flip": "mapped marker re-initialised: a keyframe or suspect_frames frames in a row reprojected it badly",
}


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator settings. Pixels, metres, radians (``_deg`` where it says so).

    ``prior_map`` (a map in ``world``) makes the estimator localise against it from the first frame,
    in its world frame; ``keep_mapping`` then says whether markers it does not hold are added.
    """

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
    # The state's yaw holds the keyframes' heading (``slam.heading``), its reference drifting by
    # heading_drift_radps: 2.5 deg/min, the worse of the thesis's two real flights against motion capture
    use_heading: bool = True
    heading_drift_radps: float = 7.3e-4
    heading_window_ns: int = 5_000_000_000  # a new yaw reference node this often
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
    # How flat a marker lies on the floor (~1 deg: a printed sheet on a real floor), not tighter. The
    # corners of foreshortened floor markers carry a bias that looks like a small tilt; held to 0.1 deg
    # (the old 0.002 rad) the marker cannot take it, so it went into the positions and moved the
    # markers sideways (issue 11). The height factor (floor_sigma_m) is what removes the height drift.
    floor_sigma_rad: float = 0.0175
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
    # Past recent_ns, dead reckoning on the state's attitude and velocity carries the last pose across
    # a gap with no marker in view for this long (0: never), so that the markers first seen after it can
    # be mapped (slam.motion). At the velocity's 0.05 m/s sigma, 5 s is 25 cm: loose enough for the
    # confirmation and the batch to settle them, not so loose that a wrong candidate fits.
    coast_max_ns: int = 5_000_000_000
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
        if not (self.heading_drift_radps > 0 and self.heading_window_ns > 0):
            raise ConfigError("heading_drift_radps and heading_window_ns must be > 0")
        if self.coast_max_ns < 0:
            raise ConfigError("coast_max_ns must be >= 0")
