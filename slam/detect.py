"""Square-marker detection and per-marker planar pose candidates. Pure: no I/O, no clock.

``MarkerDetector.detect`` finds ArUco markers with ``cv2.aruco.ArucoDetector`` (OpenCV 5), drops every
marker with a corner within ``border_fraction`` of the image border (the thesis's rule: a cut-off or
partly visible marker gives a poor pose), and solves BOTH IPPE solutions of each square with
``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)``; the estimator chooses between them.

Corners are distorted pixels, OpenCV order TL, TR, BR, BL of the printed marker; ``cam_T_marker`` maps
points of the marker frame (metres, z out of its face) into the optical camera frame.

Optional edge refinement (``DetectorConfig.edge_refine``): ArUco's corners are biased toward the marker
centre (ECOSYSTEM-NOTES). Each of the four outer border edges is re-fitted as a straight line (in
undistorted normalised coordinates) through sub-pixel intensity edge locations sampled across the edge
in the distorted image, and the corners become the intersections of adjacent lines.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np

from slam.types import FrameDetections, MarkerDetection, PoseCandidate
from tellonav.camera import CameraModel
from tellonav.errors import ConfigError, InputError
from tellonav.geometry import Transform
from tellonav.markers import aruco_dictionary, check_dictionary, marker_corners

REFINE_METHODS = {
    "NONE": cv2.aruco.CORNER_REFINE_NONE,
    "SUBPIX": cv2.aruco.CORNER_REFINE_SUBPIX,
    "CONTOUR": cv2.aruco.CORNER_REFINE_CONTOUR,
    "APRILTAG": cv2.aruco.CORNER_REFINE_APRILTAG,
}


@dataclass(frozen=True)
class DetectorConfig:
    """What to detect. Sizes in metres (outer black border side); ``border_fraction`` of width/height."""

    dictionary: str = "DICT_7X7_100"
    marker_size_m: float = 0.0957
    sizes_m: Mapping[int, float] = field(default_factory=dict)  # per-id overrides
    border_fraction: float = 0.02
    corner_refinement: str = "SUBPIX"
    ignore_ids: frozenset[int] = frozenset()
    edge_refine: bool = False

    def __post_init__(self) -> None:
        check_dictionary(self.dictionary)
        if self.corner_refinement not in REFINE_METHODS:
            raise ConfigError(f"corner_refinement {self.corner_refinement!r}: one of {', '.join(REFINE_METHODS)}")
        if not self.marker_size_m > 0 or any(not s > 0 for s in self.sizes_m.values()):
            raise ConfigError("marker sizes must be > 0 m")
        if not 0.0 <= self.border_fraction < 0.5:
            raise ConfigError(f"border_fraction must be in [0, 0.5), got {self.border_fraction}")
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


# --- edge refinement --------------------------------------------------------------------------------


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = img.shape
    x = np.clip(x, 0.0, w - 1.001)
    y = np.clip(y, 0.0, h - 1.001)
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    fx = x - x0
    fy = y - y0
    a = img[y0, x0]
    b = img[y0, x0 + 1]
    c = img[y0 + 1, x0]
    d = img[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def refine_corners_by_edges(gray: np.ndarray, corners_px: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Corners (4, 2) re-estimated from the four outer border edges; the input when the fit fails.

    For each edge: samples along it (inner 10 %..90 %), at each a 1-D intensity profile across the edge
    (±``r`` px along the image normal); the edge is where the profile crosses half-way between the dark
    inside and the bright quiet zone (sub-pixel, linear interpolation). Edge points are undistorted and a
    line is fitted by total least squares in normalised coordinates (where edges are straight); adjacent
    lines intersect in the corners, which are distorted back to pixels.
    """
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    side = float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
    if side < 12.0:
        return c
    g = gray.astype(np.float32)
    K, D = camera.K, camera.D
    centre = c.mean(axis=0)
    # half-width of the profile: about half a marker cell, at least 3 px
    r = max(3.0, min(0.5 * side / 9.0, 8.0))
    offs = np.linspace(-r, r, int(4 * r) + 1)
    lines = []
    for i in range(4):
        p, q = c[i], c[(i + 1) % 4]
        d = q - p
        length = np.linalg.norm(d)
        d = d / length
        nrm = np.array([-d[1], d[0]])
        if np.dot(nrm, (p + q) / 2 - centre) < 0:  # normal points outward (to the bright quiet zone)
            nrm = -nrm
        n_samp = max(8, int(length / 2))
        s = np.linspace(0.1, 0.9, n_samp)
        base = p[None, :] + s[:, None] * (q - p)[None, :]
        xs = base[:, 0:1] + offs[None, :] * nrm[0]
        ys = base[:, 1:2] + offs[None, :] * nrm[1]
        prof = _bilinear(g, xs.ravel(), ys.ravel()).reshape(xs.shape)
        lo = prof[:, : len(offs) // 3].mean(axis=1)
        hi = prof[:, -(len(offs) // 3) :].mean(axis=1)
        ok = hi - lo > 20.0
        pts = []
        for k in np.nonzero(ok)[0]:
            half = 0.5 * (lo[k] + hi[k])
            above = prof[k] >= half
            # last dark-to-bright crossing nearest the centre of the profile
            idx = np.nonzero(~above[:-1] & above[1:])[0]
            if idx.size == 0:
                continue
            j = idx[np.argmin(np.abs(idx - len(offs) / 2))]
            f = (half - prof[k, j]) / (prof[k, j + 1] - prof[k, j])
            o = offs[j] + f * (offs[j + 1] - offs[j])
            pts.append(base[k] + o * nrm)
        if len(pts) < 4:
            return c
        pts_a = np.array(pts).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts_a, K, D).reshape(-1, 2)
        m = und.mean(axis=0)
        _, _, vt = np.linalg.svd(und - m)
        direction = vt[0]
        normal = np.array([-direction[1], direction[0]])
        lines.append((normal, float(normal @ m)))
    out = []
    for i in range(4):
        (n1, d1), (n2, d2) = lines[(i - 1) % 4], lines[i]  # corner i lies on edges i-1 and i
        A = np.array([n1, n2])
        if abs(np.linalg.det(A)) < 1e-9:
            return c
        out.append(np.linalg.solve(A, np.array([d1, d2])))
    und_c = np.array(out)
    pts3 = np.hstack([und_c, np.ones((4, 1))])
    px, _ = cv2.projectPoints(pts3.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    px = px.reshape(4, 2)
    if np.max(np.linalg.norm(px - c, axis=1)) > 3.0:  # the fit wandered off: keep ArUco's corners
        return c
    return px


class MarkerDetector:
    """ArUco detection + border rule + IPPE candidates. Holds only its OpenCV detector object."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        self.config = config or DetectorConfig()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = REFINE_METHODS[self.config.corner_refinement]
        self._detector = cv2.aruco.ArucoDetector(aruco_dictionary(self.config.dictionary), params)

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
            found = {
                k: (
                    v
                    if near_border(v, (w, h), self.config.border_fraction)
                    else refine_corners_by_edges(gray, v, camera)
                )
                for k, v in found.items()
            }
        return detections_from_corners(found, camera, stamp_ns, (w, h), self.config)
