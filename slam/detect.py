"""Square-marker detection and per-marker planar pose candidates. Pure: no I/O, no clock.

``MarkerDetector.detect`` finds ArUco markers with ``cv2.aruco.ArucoDetector`` (OpenCV 5), drops every
marker with a corner within ``border_fraction`` of the image border (the thesis's rule: a cut-off or
partly visible marker gives a poor pose), and solves BOTH IPPE solutions of each square with
``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)``; the estimator chooses between them.

Corners are distorted pixels, OpenCV order TL, TR, BR, BL of the printed marker; ``cam_T_marker`` maps
points of the marker frame (metres, z out of its face) into the optical camera frame.

Edge refinement and the border-width correction (``DetectorConfig.edge_refine``, on by default) are
:mod:`slam.edges`'.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np

from slam.edges import (
    EdgeRefineConfig,
    border_bias_px,
    inner_white_cells,
    refine_corners_by_edges_batch,
    widen_outline,
)
from slam.types import FrameDetections, MarkerDetection, PoseCandidate
from tellonav.camera import CameraModel
from tellonav.config import Range
from tellonav.errors import ConfigError, InputError
from tellonav.geometry import Transform
from tellonav.markers import aruco_dictionary, check_dictionary, marker_corners

REFINE_METHODS = {
    "NONE": cv2.aruco.CORNER_REFINE_NONE,
    "SUBPIX": cv2.aruco.CORNER_REFINE_SUBPIX,
    "CONTOUR": cv2.aruco.CORNER_REFINE_CONTOUR,
    "APRILTAG": cv2.aruco.CORNER_REFINE_APRILTAG,
}

# The border rule's margin, a fraction of the image's width (x) and height (y). The thesis's 0.02 is the
# default for flights: a marker cut off by the frame gives a poor pose, and the next frames see it whole.
# A single photo has no next frame, so 0 (rule off) is allowed; a quarter already leaves only the centre.
BORDER_MARGIN = Range(0.0, 0.25, "of the image's width and height")


@dataclass(frozen=True)
class DetectorConfig:
    """What to detect and how. Sizes in metres (outer black border side); ``border_fraction`` of width/height.

    ``corner_refinement`` stays SUBPIX under the edge refinement: it costs ~0.15 ms a frame, and on the
    real ChArUco photos (27 px markers, where ArUco's unrefined corners are up to 2 px off) edge
    refinement from unrefined corners put the worst marker pair 8 mm off against 3 mm from SUBPIX
    corners. The thresholding and sampling settings were chosen
    on simulator renders and the real photos (``benchmarks/bench_slam_speed.py``, the detect tests):
    adaptive threshold windows 5 and 9 px (two passes instead of OpenCV's three, 3-23 px) and 3 px per
    cell with a 20 % ignored margin find as many markers or more at about a third of the time.
    """

    dictionary: str = "DICT_7X7_100"
    marker_size_m: float = 0.0957
    sizes_m: Mapping[int, float] = field(default_factory=dict)  # per-id overrides
    border_fraction: float = 0.02
    corner_refinement: str = "SUBPIX"
    ignore_ids: frozenset[int] = frozenset()
    edge_refine: bool = True
    threshold_windows_px: tuple[int, ...] = (5, 9)  # odd adaptive-threshold window sizes, evenly spaced
    pixels_per_cell: int = 3  # ArUco samples each cell on a grid this size when reading the bits
    ignored_margin_per_cell: float = 0.2  # ... ignoring this fraction of the cell at its rim

    def __post_init__(self) -> None:
        check_dictionary(self.dictionary)
        if self.corner_refinement not in REFINE_METHODS:
            raise ConfigError(f"corner_refinement {self.corner_refinement!r}: one of {', '.join(REFINE_METHODS)}")
        if not self.marker_size_m > 0 or any(not s > 0 for s in self.sizes_m.values()):
            raise ConfigError("marker sizes must be > 0 m")
        if self.border_fraction not in BORDER_MARGIN:
            raise ConfigError(f"border margin {BORDER_MARGIN.requirement()}, got {self.border_fraction}")
        wins = tuple(int(x) for x in self.threshold_windows_px)
        steps = {b - a for a, b in itertools.pairwise(wins)}
        if not wins or any(x < 3 or x % 2 == 0 for x in wins) or len(steps) > 1 or min(steps, default=1) <= 0:
            raise ConfigError(f"threshold_windows_px must be odd sizes >= 3, increasing evenly, got {wins}")
        if self.pixels_per_cell < 1 or not 0.0 <= self.ignored_margin_per_cell < 0.5:
            raise ConfigError("pixels_per_cell must be >= 1 and ignored_margin_per_cell in [0, 0.5)")
        object.__setattr__(self, "threshold_windows_px", wins)
        object.__setattr__(self, "ignore_ids", frozenset(int(i) for i in self.ignore_ids))
        object.__setattr__(self, "sizes_m", dict(self.sizes_m))

    def size_of(self, marker_id: int) -> float:
        return float(self.sizes_m.get(marker_id, self.marker_size_m))


def near_border(corners_px: np.ndarray, image_size: tuple[int, int], fraction: float) -> bool:
    """True when any corner lies within ``fraction`` of the width (x) or height (y) of the border."""
    w, h = image_size
    x, y = corners_px[:, 0], corners_px[:, 1]
    mx, my = fraction * w, fraction * h
    return bool(np.any(x < mx) or np.any(x > w - 1 - mx) or np.any(y < my) or np.any(y > h - 1 - my))


def pose_candidates(corners_px: np.ndarray, size_m: float, camera: CameraModel) -> tuple[PoseCandidate, ...]:
    """Both IPPE solutions ``cam_T_marker`` of a square marker, best reprojection (RMS px) first."""
    obj = marker_corners(size_m)
    img = np.ascontiguousarray(corners_px, dtype=np.float64).reshape(4, 1, 2)
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, camera.K, camera.D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    out = [
        PoseCandidate(Transform.from_rvec_tvec(rvecs[i], tvecs[i]), float(np.asarray(errs).reshape(-1)[i]))
        for i in range(int(n))
    ]
    out.sort(key=lambda c: c.reprojection_error_px)
    return tuple(out)


def make_detection(marker_id: int, corners_px: np.ndarray, size_m: float, camera: CameraModel) -> MarkerDetection:
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2).copy()
    c.setflags(write=False)
    return MarkerDetection(int(marker_id), c, float(size_m), pose_candidates(c, size_m, camera))


def detections_from_corners(
    corners_by_id: Mapping[int, np.ndarray],
    camera: CameraModel,
    stamp_ns: int,
    image_size: tuple[int, int],
    config: DetectorConfig | None = None,
) -> FrameDetections:
    """Detections from corner lists (another detector's CSV): same border rule, ignore list and sizes."""
    cfg = config or DetectorConfig()
    dets: list[MarkerDetection] = []
    rejected: list[int] = []
    for marker_id, corners in sorted(corners_by_id.items()):
        if marker_id in cfg.ignore_ids:
            continue
        c = np.asarray(corners, dtype=np.float64)
        if c.size != 8 or not np.all(np.isfinite(c)):
            raise InputError(f"marker {marker_id}: expected 4 finite corners (x, y), got {c.tolist()}")
        c = c.reshape(4, 2)
        if near_border(c, image_size, cfg.border_fraction):
            rejected.append(int(marker_id))
            continue
        dets.append(make_detection(marker_id, c, cfg.size_of(marker_id), camera))
    return FrameDetections(int(stamp_ns), (int(image_size[0]), int(image_size[1])), tuple(dets), tuple(rejected))


class MarkerDetector:
    """ArUco detection + border rule + IPPE candidates. Holds only its OpenCV detector object."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        self.config = config or DetectorConfig()
        cfg = self.config
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = REFINE_METHODS[cfg.corner_refinement]
        wins = cfg.threshold_windows_px
        params.adaptiveThreshWinSizeMin = wins[0]
        params.adaptiveThreshWinSizeMax = wins[-1]
        params.adaptiveThreshWinSizeStep = wins[1] - wins[0] if len(wins) > 1 else 10
        params.perspectiveRemovePixelPerCell = cfg.pixels_per_cell
        params.perspectiveRemoveIgnoredMarginPerCell = cfg.ignored_margin_per_cell
        dictionary = aruco_dictionary(self.config.dictionary)
        self._detector = cv2.aruco.ArucoDetector(dictionary, params)
        self._edge = EdgeRefineConfig(cells=int(dictionary.markerSize) + 2)

    def detect(self, image: np.ndarray, camera: CameraModel, stamp_ns: int) -> FrameDetections:
        """Markers in ``image`` (gray or BGR uint8) taken by ``camera`` at ``stamp_ns``."""
        if image is None or image.ndim not in (2, 3) or image.size == 0:
            raise InputError(f"detect: expected a gray or BGR image, got shape {getattr(image, 'shape', None)}")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = gray.shape
        corners, ids, _ = self._detector.detectMarkers(gray)
        found: dict[int, np.ndarray] = {}
        if ids is not None:
            for marker_id, cs in zip(np.asarray(ids).reshape(-1), corners, strict=True):
                mid = int(marker_id)
                if mid in self.config.ignore_ids:
                    continue
                c = np.asarray(cs, dtype=np.float64).reshape(4, 2)
                if mid in found:  # the same id twice in one frame: ambiguous, use neither
                    found[mid] = np.full((4, 2), np.nan)
                    continue
                found[mid] = c
        found = {k: v for k, v in found.items() if np.all(np.isfinite(v))}
        if self.config.edge_refine:
            # markers at the border are dropped later anyway: refine only the others, all in one batch
            inner = [k for k, v in found.items() if not near_border(v, (w, h), self.config.border_fraction)]
            if inner:
                refined = refine_corners_by_edges_batch(gray, np.stack([found[k] for k in inner]), camera, self._edge)
                if self._edge.ring_bias:
                    white = np.stack([inner_white_cells(self.config.dictionary, k) for k in inner])
                    cells = self._edge.cells
                    bias_px = border_bias_px(gray, refined, white, camera, cells, self._edge)
                    refined = widen_outline(refined, bias_px, camera)
                found.update(zip(inner, refined, strict=True))
        return detections_from_corners(found, camera, stamp_ns, (w, h), self.config)
