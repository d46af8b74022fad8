"""Square-marker detection and per-marker planar pose candidates. Pure: no I/O, no clock.

``MarkerDetector.detect`` finds ArUco markers with ``cv2.aruco.ArucoDetector`` (OpenCV 5), drops every
marker with a corner within ``border_fraction`` of the image border (the thesis's rule: a cut-off or
partly visible marker gives a poor pose), and solves BOTH IPPE solutions of each square with
``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)``; the estimator chooses between them.

Corners are distorted pixels, OpenCV order TL, TR, BR, BL of the printed marker; ``cam_T_marker`` maps
points of the marker frame (metres, z out of its face) into the optical camera frame.

Edge refinement (``DetectorConfig.edge_refine``, on by default): ArUco's corners are biased toward the
marker centre (ECOSYSTEM-NOTES), which makes maps 1-3.5 % too large. Each of the four outer border edges
is re-fitted as a straight line (in undistorted normalised coordinates) through sub-pixel intensity edge
locations sampled across the edge in the distorted image, and the corners become the intersections of
adjacent lines. All edges of all markers of a frame are refined at once (``refine_corners_by_edges_batch``).

Border-width correction (``EdgeRefineConfig.ring_bias``, on): a real camera blurs in linear light and
stores grey levels through a gamma, so a half-way crossing lies on the ink side of the true edge (about
0.45 sigma of the blur at gamma 2.2) and every outline comes out small. The frame's bias is measured from
the black border's inner edges, which it moves the other way (``border_bias_cells``), and the outlines
are widened by it (``widen_outline``); on a picture without the bias (the simulator's) it measures ~0.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np

from slam.projection import undistort_px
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


# --- edge refinement --------------------------------------------------------------------------------

_PROFILE_TAPS = 17  # samples per intensity profile across an edge
_ZERO3 = np.zeros(3)
_MIN_SIDE_PX = 12.0  # smaller markers keep ArUco's corners: too few pixels per cell for a profile


@dataclass(frozen=True)
class EdgeRefineConfig:
    """Tuning of ``refine_corners_by_edges_batch``. Pixels and grey levels.

    A refined corner may move ``max(max_shift_px, max_shift_fraction * longest side)`` from ArUco's:
    ArUco's usual error is 0.2-0.7 px, but on strongly foreshortened floor markers (sides 10-25 px by
    60-80 px) its corners were measured up to 2.9 px off, and the refinement finds those edges correctly.
    """

    cells: int = 9  # cells across the marker incl. its black border (7x7 data bits + 2)
    max_shift_px: float = 1.5  # a refined corner further than the limit from ArUco's keeps ArUco's
    max_shift_fraction: float = 0.05  # ... the limit grows with the marker's longest side
    min_contrast: float = 20.0  # quiet zone minus ink below this: no edge in that profile
    samples_per_edge: tuple[int, int] = (8, 24)  # fewest, most samples along an edge (about 1 per 2 px)
    min_valid_fraction: float = 0.25  # an edge with fewer good samples keeps the previous line
    repeat_shift_px: float = 1.0  # markers whose corners moved more than this get a second, re-centred pass
    min_reach_px: float = 3.5  # an intensity profile reaches at least this far each side of the edge ...
    max_reach_px: float = 8.0  # ... and at most this far
    max_reach_cells: float = 1.5  # ... and at most this many border cells (wins over min_reach_px)
    # the edges' bias from blur under a gamma, measured from the border's width (``border_bias_cells``)
    ring_bias: bool = True
    min_ring_cell_px: float = 5.0  # sides whose cells are less deep than this read no inner edges ...
    min_ring_samples: int = 12  # ... and fewer edge profiles than this in a frame give no bias
    max_ring_bias_cells: float = 0.25  # a larger measured bias is cut to this

    def __post_init__(self) -> None:
        if (
            self.cells < 3
            or not self.max_shift_px > 0
            or not 0 < self.min_valid_fraction <= 1
            or not 0 < self.min_reach_px <= self.max_reach_px
            or not self.max_reach_cells > 0
        ):
            raise ConfigError(f"edge refinement: bad settings {self}")


def _distort(normalised: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Pixels (N, 2) of undistorted normalised image points (N, 2), through the camera's lens."""
    pts = np.column_stack([normalised, np.ones(len(normalised))]).reshape(-1, 1, 3)
    px, _ = cv2.projectPoints(pts, _ZERO3, _ZERO3, camera.K, camera.D)
    return px.reshape(-1, 2)


def _undistort(px: np.ndarray, camera: CameraModel) -> np.ndarray:
    return undistort_px(camera, px)


_NEXT = np.array([1, 2, 3, 0])  # edge i runs from corner i to corner i+1
_PREV = np.array([3, 0, 1, 2])  # corner i lies on edges i-1 and i
_TAPS = np.linspace(-1.0, 1.0, _PROFILE_TAPS)
# distance of each tap gap from the profile's centre: of several crossings, the nearest one wins
_GAP_DIST = np.abs(np.arange(_PROFILE_TAPS - 1) - 0.5 * (_PROFILE_TAPS - 2))


def _crossings(prof: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each profile (rows, taps) crosses half-way between its dark and bright ends (the mean of
    its first and last third), in tap units (-1..1), the crossing nearest the centre; whether it has a
    dark-to-bright crossing; and its contrast (bright minus dark)."""
    third = _PROFILE_TAPS // 3
    lo = prof[:, :third].mean(axis=1)
    hi = prof[:, -third:].mean(axis=1)
    half = 0.5 * (lo + hi)
    above = prof >= half[:, None]
    rising = ~above[:, :-1] & above[:, 1:]  # (rows, T-1): dark-to-bright crossings
    j = np.argmin(np.where(rising, _GAP_DIST, np.inf), axis=1)
    r_idx = np.arange(prof.shape[0])
    p0 = prof[r_idx, j]
    p1 = prof[r_idx, j + 1]
    frac = np.clip((half - p0) / np.where(p1 > p0, p1 - p0, 1.0), 0.0, 1.0)
    return _TAPS[j] + frac * (2.0 / (_PROFILE_TAPS - 1)), rising[r_idx, j], hi - lo


def _edge_pass(gray: np.ndarray, c: np.ndarray, camera: CameraModel, cfg: EdgeRefineConfig) -> np.ndarray:
    """One refinement of corners ``c`` (m, 4, 2), profiles centred on the current edges; (m, 4, 2) px.

    Written with few, whole-batch numpy operations: the per-call overhead, not the arithmetic, is the cost.
    """
    m = c.shape[0]
    nxt = c[:, _NEXT]
    edge = nxt - c
    length = np.sqrt(edge[..., 0] ** 2 + edge[..., 1] ** 2)  # (m, 4)
    normal = np.empty_like(edge)
    normal[..., 0] = -edge[..., 1]
    normal[..., 1] = edge[..., 0]
    normal /= np.maximum(length, 1e-9)[..., None]
    # every normal points outward, from the dark border to the bright quiet zone
    flip = np.sum(normal * (nxt + c - 2.0 * c.mean(axis=1, keepdims=True)), axis=2) < 0.0
    normal[flip] *= -1.0
    # Half-width of each edge's profile: half a border cell ACROSS that edge (the marker's extent along the
    # edge's normal / cells; on a foreshortened floor marker the long edges get short profiles), so the
    # ends sit in the black border and the quiet zone; but at least ``min_reach_px``: the dark and bright
    # levels are read at the ends, and a real camera's edge (blur, demosaicing, JPEG/H.264) spreads 2-3 px
    # each way. With 3 px the ChArUco photos' 27 px markers came out 0.13 px too small all round (their map
    # 0.9 % too large); with 3.5 px, 0.08 px.
    opposite = 0.5 * (np.roll(c + nxt, -2, axis=1) - (c + nxt))  # each edge's midpoint to the opposite's
    across = np.abs(np.sum(opposite * normal, axis=2))  # (m, 4)
    cell = across / cfg.cells
    # ... yet never more than ``max_reach_cells``: beyond it a profile on a strongly foreshortened marker
    # (cells under 2.5 px across) reads the data bits and the floor past the quiet zone, which put those
    # edges 0.17 px inside on the simulator's floor flights (0.09 px with the cap)
    reach = np.minimum(np.clip(0.5 * cell, cfg.min_reach_px, cfg.max_reach_px), cfg.max_reach_cells * cell)
    reach = np.maximum(reach, 1.5)  # (m, 4)
    s_lo, s_hi = cfg.samples_per_edge
    n_s = int(np.clip(length.max() / 2.0, s_lo, s_hi))
    s = np.linspace(0.1, 0.9, n_s)
    base = c[:, :, None, :] + s[None, None, :, None] * edge[:, :, None, :]  # (m, 4, S, 2)
    step = (normal * reach[:, :, None])[:, :, None, None, :]  # (m, 4, 1, 1, 2)
    grid = (base[:, :, :, None, :] + _TAPS[None, None, None, :, None] * step).astype(np.float32)  # (m,4,S,T,2)
    rows = m * 4 * n_s
    prof = cv2.remap(
        gray, grid.reshape(rows, _PROFILE_TAPS, 2), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    ).astype(np.float32)
    o_tap, ok, contrast = _crossings(prof)
    ok &= contrast > cfg.min_contrast
    o = o_tap.reshape(m, 4, n_s, 1)
    pts = base + o * step[:, :, 0]  # (m, 4, S, 2)
    und = _undistort(np.concatenate([pts.reshape(rows, 2), c.reshape(-1, 2)]), camera)
    und_c = und[rows:].reshape(m, 4, 2)
    und = und[:rows].reshape(m, 4, n_s, 2)
    ok = ok.reshape(m, 4, n_s)
    tol = 1.0 / (0.5 * (camera.fx + camera.fy))  # one pixel in normalised units
    for it in range(2):  # fit, drop samples far off the line, refit
        w = ok.astype(np.float64)
        n_ok = np.maximum(w.sum(axis=2), 1.0)
        mean = np.einsum("mes,mesk->mek", w, und) / n_ok[..., None]  # (m, 4, 2)
        dx = (und - mean[:, :, None, :]) * w[..., None]
        sxx = np.einsum("mes,mes->me", dx[..., 0], dx[..., 0])
        syy = np.einsum("mes,mes->me", dx[..., 1], dx[..., 1])
        sxy = np.einsum("mes,mes->me", dx[..., 0], dx[..., 1])
        theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of the major axis (total least squares)
        nx, ny = -np.sin(theta), np.cos(theta)
        off = nx * mean[..., 0] + ny * mean[..., 1]
        if it == 1:
            break
        resid = np.abs(und[..., 0] * nx[..., None] + und[..., 1] * ny[..., None] - off[..., None])
        # residual scale from the minor-axis spread; keep at least half a pixel
        rms = np.sqrt(np.maximum(0.5 * (sxx + syy - np.hypot(sxx - syy, 2.0 * sxy)), 0.0) / n_ok)
        ok &= resid < np.maximum(0.5 * tol, 3.0 * rms)[..., None]
    # an edge with too few good samples keeps the line through its two current corners
    d = und_c[:, _NEXT] - und_c
    dn = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-12)
    good = ok.sum(axis=2) >= max(4, int(np.ceil(cfg.min_valid_fraction * n_s)))
    nx = np.where(good, nx, -d[..., 1] / dn)
    ny = np.where(good, ny, d[..., 0] / dn)
    off = np.where(good, off, nx * und_c[..., 0] + ny * und_c[..., 1])
    # corner i = intersection of lines i-1 and i (Cramer's rule)
    ax, ay, ao = nx[:, _PREV], ny[:, _PREV], off[:, _PREV]
    det = ax * ny - ay * nx
    sane = np.abs(det) > 1e-12
    det = np.where(sane, det, 1.0)
    pts3 = np.empty((m * 4, 3))
    pts3[:, 0] = ((ao * ny - ay * off) / det).ravel()
    pts3[:, 1] = ((ax * off - ao * nx) / det).ravel()
    pts3[:, 2] = 1.0
    px, _ = cv2.projectPoints(pts3.reshape(-1, 1, 3), _ZERO3, _ZERO3, camera.K, camera.D)
    px = px.reshape(m, 4, 2)
    return np.where((sane & np.isfinite(px).all(axis=2))[..., None], px, c)


def refine_corners_by_edges_batch(
    gray: np.ndarray, corners_px: np.ndarray, camera: CameraModel, config: EdgeRefineConfig | None = None
) -> np.ndarray:
    """Corners (M, 4, 2) of M markers re-estimated from their outer border edges, all at once.

    ``gray``: uint8 image; ``corners_px``: ArUco's corners (distorted pixels, TL, TR, BR, BL). For every
    edge of every marker, intensity profiles are sampled across the edge (inner 10 %..90 % of it, about
    half a border cell each way along the outward normal, within ``EdgeRefineConfig``'s reach limits) with
    ONE ``cv2.remap``; the edge lies where each profile crosses half-way between the dark border and the
    bright quiet zone (sub-pixel, linear interpolation). The edge points are undistorted and a line fitted
    per edge by total least squares in normalised coordinates (where edges are straight whatever the
    lens), with one pass rejecting outliers; adjacent lines intersect in the corners, which are distorted
    back to pixels. Markers whose corners moved far get a second pass centred on the new edges. An edge
    with too few good samples keeps its previous line; a corner that ends up too far from ArUco's
    (``EdgeRefineConfig``) keeps ArUco's.
    """
    cfg = config or EdgeRefineConfig()
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    out = c.copy()
    if c.shape[0] == 0:
        return out
    side = np.linalg.norm(c - np.roll(c, -1, axis=1), axis=2).mean(axis=1)
    big = np.nonzero((side >= _MIN_SIDE_PX) & np.all(np.isfinite(c), axis=(1, 2)))[0]
    if big.size == 0:
        return out
    c0 = c[big]
    r = _edge_pass(gray, c0, camera, cfg)
    again = np.nonzero(np.max(np.linalg.norm(r - c0, axis=2), axis=1) > cfg.repeat_shift_px)[0]
    if again.size:
        r[again] = _edge_pass(gray, r[again], camera, cfg)
    longest = np.linalg.norm(c0 - np.roll(c0, -1, axis=1), axis=2).max(axis=1)
    limit = np.maximum(cfg.max_shift_px, cfg.max_shift_fraction * longest)
    keep = np.linalg.norm(r - c0, axis=2) <= limit[:, None]
    out[big] = np.where(keep[..., None], r, c0)
    return out


def refine_corners_by_edges(
    gray: np.ndarray, corners_px: np.ndarray, camera: CameraModel, config: EdgeRefineConfig | None = None
) -> np.ndarray:
    """One marker's corners (4, 2) refined by ``refine_corners_by_edges_batch``."""
    return refine_corners_by_edges_batch(gray, np.asarray(corners_px).reshape(1, 4, 2), camera, config)[0]


def inner_white_cells(dictionary: str, marker_id: int) -> np.ndarray:
    """(4, cells - 2) bool: which data cells touch the black border's inner edge along each side, in the
    side's direction (side i runs from corner i to corner i + 1, TL TR BR BL), white."""
    d = aruco_dictionary(dictionary)
    n = int(d.markerSize) + 2
    bits = cv2.aruco.generateImageMarker(d, int(marker_id), n, borderBits=1) > 127
    inner = slice(1, n - 1)
    return np.stack([bits[1, inner], bits[inner, n - 2], bits[n - 2, inner][::-1], bits[inner, 1][::-1]])


_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], np.float32)  # TL TR BR BL, x right, y down


def border_bias_cells(
    gray: np.ndarray,
    corners_px: np.ndarray,
    inner_white: np.ndarray,
    camera: CameraModel,
    cells: int,
    config: EdgeRefineConfig | None = None,
) -> float:
    """How far (in border cells) the frame's outer edges were found inside the true outline: measured
    from the black border's width, which the same bias narrows by twice as much.

    A camera blurs in linear light and stores grey levels through a gamma (sRGB ~2.2): a blurred edge
    between ink and paper then crosses half-way between its grey levels on the ink side of the true
    edge, by about 0.45 sigma of the blur at gamma 2.2. The outer edges of the border (ink to the quiet
    zone's paper) move inward by it, its inner edges (ink to a white data cell) outward: the border,
    one cell wide, comes out ``1 - 2 b (1 - 1/cells)`` of the found outline's cells. The inner edges are
    read where a white data cell touches the border, across the middle of the cell, on sides whose cells
    are at least ``min_ring_cell_px`` deep; the median over the frame is the bias (one camera,
    one blur), 0 when fewer than ``min_ring_samples`` profiles have an edge."""
    cfg = config or EdgeRefineConfig()
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    depth = np.linspace(0.5, 1.5, _PROFILE_TAPS) / cells  # mid-border to mid-cell, in square units
    along_f = np.array([0.35, 0.5, 0.65])
    paths = []
    for k in range(c.shape[0]):
        if not np.all(np.isfinite(c[k])):
            continue
        # a side's profiles run along the two sides next to it: their length sets the cells' size there
        side_px = np.linalg.norm(c[k] - np.roll(c[k], -1, axis=0), axis=1)
        across_px = 0.5 * (side_px[_PREV] + side_px[_NEXT])
        square_to_image = cv2.getPerspectiveTransform(_SQUARE, _undistort(c[k], camera).astype(np.float32))
        for side in range(4):
            j = np.nonzero(inner_white[k, side])[0]
            if j.size == 0 or across_px[side] / cells < cfg.min_ring_cell_px:
                continue
            a = ((1 + j[:, None] + along_f[None, :]) / cells).reshape(-1, 1) * np.ones((1, depth.size))
            b = np.broadcast_to(depth, a.shape)
            # (x, y) in the square of each side: along it, and inward from it
            x, y = ((a, b), (1 - b, a), (1 - a, 1 - b), (b, 1 - a))[side]
            pts = np.stack([x, y], -1).reshape(-1, 1, 2)
            paths.append(cv2.perspectiveTransform(pts, square_to_image).reshape(-1, 2))
    if not paths:
        return 0.0
    grid = _distort(np.concatenate(paths), camera).reshape(-1, _PROFILE_TAPS, 2).astype(np.float32)
    prof = cv2.remap(gray, grid, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    o_tap, ok, contrast = _crossings(prof)
    ok &= contrast > cfg.min_contrast
    if ok.sum() < cfg.min_ring_samples:
        return 0.0
    width = 1.0 + 0.5 * float(np.median(o_tap[ok]))  # the border's width, in the found outline's cells
    bias = (1.0 - width) / (2.0 * (1.0 - 1.0 / cells))
    return float(np.clip(bias, -cfg.max_ring_bias_cells, cfg.max_ring_bias_cells))


def widen_outline(corners_px: np.ndarray, bias_cells: float, camera: CameraModel, cells: int) -> np.ndarray:
    """Corners (M, 4, 2) of outlines grown by ``bias_cells`` border cells on every side (in the marker's
    plane: through the homography of each outline, in undistorted coordinates)."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    if bias_cells == 0.0 or c.shape[0] == 0:
        return c.copy()
    e = bias_cells / cells
    grown = np.array([[-e, -e], [1 + e, -e], [1 + e, 1 + e], [-e, 1 + e]], np.float32).reshape(-1, 1, 2)
    out = c.copy()
    for k in range(c.shape[0]):
        if not np.all(np.isfinite(c[k])):
            continue
        square_to_image = cv2.getPerspectiveTransform(_SQUARE, _undistort(c[k], camera).astype(np.float32))
        out[k] = _distort(cv2.perspectiveTransform(grown, square_to_image).reshape(4, 2), camera)
    return out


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
                    bias = border_bias_cells(gray, refined, white, camera, cells, self._edge)
                    refined = widen_outline(refined, bias, camera, cells)
                found.update(zip(inner, refined, strict=True))
        return detections_from_corners(found, camera, stamp_ns, (w, h), self.config)
