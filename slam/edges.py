"""The markers' corners found again from their edges, and the border-width correction. Pure: no I/O.

Edge refinement (``DetectorConfig.edge_refine``, on by default): ArUco's corners are biased toward the
marker centre (ECOSYSTEM-NOTES), which makes maps 1-3.5 % too large. Each of the four outer border edges
is re-fitted as a straight line (in undistorted normalised coordinates) through sub-pixel intensity edge
locations sampled across the edge in the distorted image, and the corners become the intersections of
adjacent lines. All edges of all markers of a frame are refined at once (``refine_corners_by_edges_batch``).

Border-width correction (``EdgeRefineConfig.ring_bias``, on): a real camera blurs in linear light and
stores grey levels through a gamma, so a half-way crossing lies on the ink side of the true edge (about
0.45 sigma of the blur at gamma 2.2) and every outline comes out small. The frame's bias is measured from
the black border's inner edges, which it moves the other way (``border_bias_px``), and the outlines
are widened by it (``widen_outline``), in pixels: the blur is the camera's, so a marker too small or too
foreshortened to be read takes the bias the frame's larger ones show. On a picture without the bias (the
simulator's) it measures ~0.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from slam.projection import undistort_px
from tellonav.camera import CameraModel
from tellonav.errors import ConfigError
from tellonav.markers import aruco_dictionary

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
    # the edges' bias from blur under a gamma, measured from the border's width (``border_bias_px``)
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


def _extent_across_px(corners_px: np.ndarray) -> np.ndarray:
    """Per side of one outline (4, 2), the marker's extent across it in pixels: the mean length of the
    two sides next to it, along which a profile across that side runs."""
    side_px = np.linalg.norm(corners_px - np.roll(corners_px, -1, axis=0), axis=1)
    return 0.5 * (side_px[_PREV] + side_px[_NEXT])


def border_bias_px(
    gray: np.ndarray,
    corners_px: np.ndarray,
    inner_white: np.ndarray,
    camera: CameraModel,
    cells: int,
    config: EdgeRefineConfig | None = None,
) -> float:
    """How far (in pixels) the frame's outer edges were found inside the true outline: measured from
    the black border's width, which the same bias narrows by twice as much.

    A camera blurs in linear light and stores grey levels through a gamma (sRGB ~2.2): a blurred edge
    between ink and paper then crosses half-way between its grey levels on the ink side of the true
    edge, by about 0.45 sigma of the blur at gamma 2.2. The outer edges of the border (ink to the quiet
    zone's paper) move inward by it, its inner edges (ink to a white data cell) outward: the border,
    one cell wide, comes out ``1 - 2 b (1 - 1/cells)`` of the found outline's cells. The inner edges are
    read where a white data cell touches the border, across the middle of the cell, on sides whose cells
    are at least ``min_ring_cell_px`` deep. Each profile's bias is turned into pixels by its side's cell
    depth: the blur is the camera's, a few tenths of a pixel whatever the marker's size, so the median
    over the frame applies as well to the markers too small (or too foreshortened) to be read, which a
    bias in cells would under-correct by their cells' smaller size. 0 when fewer than
    ``min_ring_samples`` profiles have an edge."""
    cfg = config or EdgeRefineConfig()
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    depth = np.linspace(0.5, 1.5, _PROFILE_TAPS) / cells  # mid-border to mid-cell, in square units
    along_f = np.array([0.35, 0.5, 0.65])
    paths = []
    cell_px = []  # per profile: its side's cell depth (px)
    for k in range(c.shape[0]):
        if not np.all(np.isfinite(c[k])):
            continue
        across_px = _extent_across_px(c[k])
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
            cell_px.append(np.full(a.shape[0], across_px[side] / cells))
    if not paths:
        return 0.0
    grid = _distort(np.concatenate(paths), camera).reshape(-1, _PROFILE_TAPS, 2).astype(np.float32)
    prof = cv2.remap(gray, grid, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    o_tap, ok, contrast = _crossings(prof)
    ok &= contrast > cfg.min_contrast
    if ok.sum() < cfg.min_ring_samples:
        return 0.0
    width = 1.0 + 0.5 * o_tap[ok]  # each profile's border width, in the found outline's cells
    bias_cells = np.clip((1.0 - width) / (2.0 * (1.0 - 1.0 / cells)), -cfg.max_ring_bias_cells, cfg.max_ring_bias_cells)
    return float(np.median(bias_cells * np.concatenate(cell_px)[ok]))


def widen_outline(corners_px: np.ndarray, bias_px: float, camera: CameraModel) -> np.ndarray:
    """Corners (M, 4, 2) of outlines whose every side is moved out by ``bias_px`` pixels (in the
    marker's plane, through the homography of each outline in undistorted coordinates: each side by
    ``bias_px`` over the outline's extent across it, so a foreshortened marker's short sides move as
    far in the image as its long ones)."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    if bias_px == 0.0 or c.shape[0] == 0:
        return c.copy()
    out = c.copy()
    for k in range(c.shape[0]):
        if not np.all(np.isfinite(c[k])):
            continue
        # per side (top, right, bottom, left), in square units
        e = bias_px / np.maximum(_extent_across_px(c[k]), 1e-9)
        grown = np.array(
            [[-e[3], -e[0]], [1 + e[1], -e[0]], [1 + e[1], 1 + e[2]], [-e[3], 1 + e[2]]], np.float32
        ).reshape(-1, 1, 2)
        square_to_image = cv2.getPerspectiveTransform(_SQUARE, _undistort(c[k], camera).astype(np.float32))
        out[k] = _distort(cv2.perspectiveTransform(grown, square_to_image).reshape(4, 2), camera)
    return out
