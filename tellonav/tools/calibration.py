"""Camera calibration from views of a chessboard or a ChArUco board: the board, finding it in a picture,
how sharp it is there, and the solve. Pure: pictures come in as arrays, nothing is read or written here.

Boards (all lengths in metres):

* a chessboard of ``cols`` x ``rows`` *inner* corners (OpenCV's ``patternSize``; the sample set's 9x6),
  squares ``square_m``; corner ``i`` is at ``(i % cols, i // cols) * square_m`` on the board, in the
  order ``cv2.findChessboardCorners`` returns them;
* a ChArUco board of ``cols`` x ``rows`` *squares* with markers of ``marker_m`` from ``dictionary``; its
  inner corner ``i`` is OpenCV's ChArUco id ``i``, at ``board.getChessboardCorners()[i]`` (since OpenCV 4.6
  the board's origin is its top-left corner; ``legacy`` is the pattern older OpenCV drew for an even number
  of rows).

Chessboard corners are refined with ``cv2.cornerSubPix`` with the 11 px half-window of OpenCV's
calibration sample and tutorial, until they move less than 0.001 px (at most 100 iterations: converged,
so the result does not depend on where the detector started them), except that the half-window never
exceeds half the view's smallest corner spacing: a window reaching the next grid line pulls the corners
of a small or distant board off (measured on renders: boards with 13-20 px squares came out 2.5 % short
in focal length with 11 px, within 0.3 % with half their spacing). ChArUco corners are OpenCV's
``CharucoDetector``'s; with a first calibration they can be found again from the board's pose
(:meth:`BoardDetector.refine`), as OpenCV's ``calibrate_camera_charuco`` sample does between its two
calibrations.

Sharpness (:func:`edge_width_px`): the width, in pixels, of the board's black-white edges where they
cross the middle of each pair of neighbouring corners: contrast over the steepest slope of the intensity
profile across the edge (1 px for a perfect step, 2.5 sigma for a Gaussian blur of sigma px). It does not
depend on how large the board appears, and it is taken per direction (the edges along the board's rows,
and along its columns), so a view blurred by motion along one direction counts as blurred.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tellonav.config import Range
from tellonav.errors import ConfigError, InputError

KINDS = ("chessboard", "charuco")
GRID = Range(3, 100, "", integer=True)  # corners (chessboard) or squares (ChArUco) along a side
LENGTH_M = Range(0.0, 1.0, "m", lo_open=True)
SUBPIX_WINDOW_PX = Range(2, 30, "px", integer=True)
DEFAULT_SUBPIX_WINDOW_PX = 11  # OpenCV's calibration sample and tutorial
MIN_CHARUCO_CORNERS = 6  # fewer cannot pin a view's pose and the intrinsics both
FIX_ASPECT_RATIO = "FIX_ASPECT_RATIO"


@dataclass(frozen=True)
class Board:
    """A calibration board; see the module's docstring for what ``cols`` and ``rows`` count."""

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = ""
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"board kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        for name, n in (("cols", self.cols), ("rows", self.rows)):
            if n not in GRID:
                raise ConfigError(f"board {name} {GRID.requirement()}, got {n}")
        if self.square_m not in LENGTH_M:
            raise ConfigError(f"--square {LENGTH_M.requirement()}, got {self.square_m}")
        if self.kind == "charuco":
            if self.marker_m not in LENGTH_M:
                raise ConfigError(f"--marker {LENGTH_M.requirement()}, got {self.marker_m}")
            if self.marker_m >= self.square_m:
                raise ConfigError(
                    f"--marker {self.marker_m:g} m must be smaller than --square {self.square_m:g} m "
                    "(the marker sits inside a white square)"
                )
            if not self.dictionary:
                raise ConfigError("a ChArUco board needs its --dictionary")

    @property
    def corner_grid(self) -> tuple[int, int]:
        """Inner corners per row and per column."""
        if self.kind == "chessboard":
            return self.cols, self.rows
        return self.cols - 1, self.rows - 1

    @property
    def corner_count(self) -> int:
        gx, gy = self.corner_grid
        return gx * gy

    @property
    def marker_count(self) -> int:
        return (self.cols * self.rows) // 2 if self.kind == "charuco" else 0

    def corner_xy(self, ids: np.ndarray) -> np.ndarray:
        """Board-plane positions (N, 2) in metres of the inner corners ``ids``."""
        gx, _ = self.corner_grid
        ids = np.asarray(ids, dtype=np.int64)
        col, row = ids % gx, ids // gx
        offset = 0.0 if self.kind == "chessboard" else self.square_m  # ChArUco: the first inner corner
        return np.stack([offset + col * self.square_m, offset + row * self.square_m], axis=1).astype(np.float64)

    def object_points(self, ids: np.ndarray) -> np.ndarray:
        xy = self.corner_xy(ids)
        return np.column_stack([xy, np.zeros(len(xy))]).astype(np.float32)

    def outline_xy(self) -> np.ndarray:
        """The four outer inner corners (4, 2), in the order (0, 0), (max, 0), (max, max), (0, max)."""
        gx, gy = self.corner_grid
        return self.corner_xy(np.array([0, gx - 1, gx * gy - 1, gx * (gy - 1)]))

    def symmetries(self) -> tuple[tuple[int, int, int, int], ...]:
        """Orderings of :meth:`outline_xy` under which the same board can be detected: a chessboard has no
        mark, so OpenCV may number it from either end (and a square one from any of its corners); a
        ChArUco board's markers fix its numbering."""
        if self.kind == "charuco":
            return ((0, 1, 2, 3),)
        gx, gy = self.corner_grid
        if gx == gy:
            return ((0, 1, 2, 3), (1, 2, 3, 0), (2, 3, 0, 1), (3, 0, 1, 2))
        return ((0, 1, 2, 3), (2, 3, 0, 1))

    def describe(self) -> str:
        if self.kind == "chessboard":
            return f"chessboard {self.cols}x{self.rows} inner corners, squares {self.square_m:g} m"
        legacy = ", legacy pattern" if self.legacy else ""
        return (
            f"ChArUco {self.cols}x{self.rows} squares, squares {self.square_m:g} m, markers {self.marker_m:g} m, "
            f"{self.dictionary}{legacy}"
        )

    def short(self) -> str:
        """``9x6 chessboard`` or ``5x7 ChArUco board``, for messages."""
        return f"{self.cols}x{self.rows} {'chessboard' if self.kind == 'chessboard' else 'ChArUco board'}"


def parse_grid(text: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``; ValueError with the reason otherwise (3..100 a side)."""
    parts = text.strip().lower().replace("×", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"expected COLSxROWS like 9x6, got {text!r}")
    a, b = (int(p) for p in parts)
    for n in (a, b):
        if n not in GRID:
            raise ValueError(f"each side {GRID.requirement()}, got {text.strip()}")
    return a, b


# ----------------------------------------------------------------------------------- finding the board


@dataclass(frozen=True, eq=False)
class Detection:
    """A board found in one picture: its corners' ids and pixel positions, their sharpness, and (ChArUco)
    the markers found with it. ``subpix_window_px`` is the chessboard refinement's half-window (0 for
    ChArUco, whose detector chooses per corner)."""

    ids: np.ndarray  # (N,) int32, the board's inner-corner ids
    corners: np.ndarray  # (N, 2) float64, pixels
    edge_width_px: float
    subpix_window_px: int = 0
    marker_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    marker_corners: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2)))

    @property
    def count(self) -> int:
        return len(self.ids)


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    raise InputError(f"expected a grey or BGR picture, got an array of shape {image.shape}")


def min_spacing_px(board: Board, ids: np.ndarray, corners: np.ndarray) -> float:
    """The smallest distance between two neighbouring corners of the view (in a row or a column)."""
    gx, gy = board.corner_grid
    grid = np.full((gy, gx, 2), np.nan)
    grid[ids // gx, ids % gx] = corners
    steps = [np.linalg.norm(np.diff(grid, axis=1), axis=2), np.linalg.norm(np.diff(grid, axis=0), axis=2)]
    finite = np.concatenate([s[np.isfinite(s)] for s in steps])
    return float(finite.min()) if finite.size else math.inf


class BoardDetector:
    """Finds ``board`` in pictures (OpenCV's detectors, built once)."""

    def __init__(self, board: Board, subpix_window_px: int = DEFAULT_SUBPIX_WINDOW_PX) -> None:
        import cv2

        if subpix_window_px not in SUBPIX_WINDOW_PX:
            raise ConfigError(f"--subpix-window {SUBPIX_WINDOW_PX.requirement()}, got {subpix_window_px}")
        self.board = board
        self.subpix_window_px = subpix_window_px
        self._charuco = None
        if board.kind == "charuco":
            from tellonav.markers import aruco_dictionary, check_dictionary, dictionary_size

            try:
                check_dictionary(board.dictionary)
            except ConfigError as e:
                raise ConfigError(f"--dictionary: {e}") from None
            if board.marker_count > dictionary_size(board.dictionary):
                raise ConfigError(
                    f"--charuco {board.cols}x{board.rows} needs {board.marker_count} markers but {board.dictionary} "
                    f"has {dictionary_size(board.dictionary)}"
                )
            dictionary = aruco_dictionary(board.dictionary)
            self._charuco = cv2.aruco.CharucoBoard((board.cols, board.rows), board.square_m, board.marker_m, dictionary)
            self._charuco.setLegacyPattern(board.legacy)
            marker_points = [np.asarray(p, np.float32) for p in self._charuco.getObjPoints()]
            marker_ids = np.asarray(self._charuco.getIds(), np.int32)
            self._markers_board = cv2.aruco.Board(marker_points, dictionary, marker_ids)
            self._detector = cv2.aruco.CharucoDetector(self._charuco)

    def detect(self, image: np.ndarray) -> Detection | None:
        """The board in ``image`` (grey or BGR), or None when it is not there (whole, for a chessboard;
        at least :data:`MIN_CHARUCO_CORNERS` corners over two rows and columns, for ChArUco)."""
        gray = _gray(image)
        if self.board.kind == "chessboard":
            return self._detect_chessboard(gray)
        return self._detect_charuco(gray, self._detector)

    def _detect_chessboard(self, gray: np.ndarray) -> Detection | None:
        import cv2

        gx, gy = self.board.corner_grid
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        found, corners = cv2.findChessboardCorners(gray, (gx, gy), flags=flags)
        if not found or corners is None or len(corners) != gx * gy:
            return None
        ids = np.arange(gx * gy, dtype=np.int32)
        spacing = min_spacing_px(self.board, ids, corners.reshape(-1, 2).astype(np.float64))
        window = int(max(2, min(self.subpix_window_px, math.floor(spacing / 2))))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 0.001)
        refined = cv2.cornerSubPix(gray, corners, (window, window), (-1, -1), criteria).reshape(-1, 2)
        refined = refined.astype(np.float64)
        return Detection(ids, refined, edge_width_px(gray, self.board, ids, refined), subpix_window_px=window)

    def _detect_charuco(self, gray: np.ndarray, detector: object) -> Detection | None:
        corners, ids, marker_corners, marker_ids = detector.detectBoard(gray)  # type: ignore[attr-defined]
        if corners is None or ids is None or len(ids) < MIN_CHARUCO_CORNERS:
            return None
        ids = ids.reshape(-1).astype(np.int32)
        corners = corners.reshape(-1, 2).astype(np.float64)
        gx, _ = self.board.corner_grid
        if len(np.unique(ids % gx)) < 2 or len(np.unique(ids // gx)) < 2:
            return None  # all in one row or column: no plane to calibrate with
        order = np.argsort(ids)
        ids, corners = ids[order], corners[order]
        m_ids = np.zeros(0, np.int32) if marker_ids is None else marker_ids.reshape(-1).astype(np.int32)
        m_corners = np.array([np.asarray(c).reshape(4, 2) for c in marker_corners], dtype=np.float64)
        if m_corners.size == 0:
            m_corners = np.zeros((0, 4, 2))
        return Detection(ids, corners, edge_width_px(gray, self.board, ids, corners), 0, m_ids, m_corners)

    def refine(self, image: np.ndarray, detection: Detection, K: np.ndarray, D: np.ndarray) -> Detection:
        """ChArUco only: the view's corners found again from the board's pose under a first calibration
        (``K``, ``D``) instead of each marker's homography, as OpenCV's ``calibrate_camera_charuco`` does.
        A corner that moves more than 1 px, or that the first detection did not have, is not taken: the
        first calibration may be poor, and refinement from a wrong start may land on a marker's corner."""
        import cv2

        if self._charuco is None:
            return detection
        params = cv2.aruco.CharucoParameters()
        params.cameraMatrix = np.asarray(K, np.float64)
        params.distCoeffs = np.asarray(D, np.float64).reshape(1, -1)
        again = self._detect_charuco(_gray(image), cv2.aruco.CharucoDetector(self._charuco, params))
        if again is None:
            return detection
        corners = detection.corners.copy()
        where = {int(i): k for k, i in enumerate(again.ids)}
        for k, i in enumerate(detection.ids):
            j = where.get(int(i))
            if j is not None and float(np.linalg.norm(again.corners[j] - corners[k])) <= 1.0:
                corners[k] = again.corners[j]
        return Detection(
            detection.ids, corners, detection.edge_width_px, 0, detection.marker_ids, detection.marker_corners
        )

    def marker_points(self, detection: Detection) -> tuple[np.ndarray, np.ndarray] | None:
        """ChArUco: the board-frame and image points of the view's marker corners (for the first
        calibration), or None with fewer than two markers."""
        if self._charuco is None or len(detection.marker_ids) < 2:
            return None
        corners = [c.reshape(1, 4, 2).astype(np.float32) for c in detection.marker_corners]
        obj, img = self._markers_board.matchImagePoints(corners, detection.marker_ids.reshape(-1, 1))
        if obj is None or len(obj) < 8:
            return None
        return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


# ----------------------------------------------------------------------------------- sharpness


def _edge_pairs(board: Board, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (into ``ids``) of neighbours along a row, and along a column."""
    gx, _ = board.corner_grid
    where = {int(i): k for k, i in enumerate(ids)}
    rows, cols = [], []
    for k, i in enumerate(ids):
        i = int(i)
        if i % gx < gx - 1 and i + 1 in where:
            rows.append((k, where[i + 1]))
        if i + gx in where:
            cols.append((k, where[i + gx]))
    return np.array(rows, dtype=np.int64).reshape(-1, 2), np.array(cols, dtype=np.int64).reshape(-1, 2)


def _profile_half_length(board: Board) -> float:
    """How far, as a fraction of the corner spacing, an edge profile reaches either side of the edge:
    into the middle of a chessboard's squares, but only into a ChArUco square's white margin, not its
    marker."""
    if board.kind == "chessboard":
        return 0.35
    return min(0.35, 0.8 * (board.square_m - board.marker_m) / (2 * board.square_m))


def edge_widths_px(gray: np.ndarray, p: np.ndarray, q: np.ndarray, half_length: float) -> np.ndarray:
    """The widths (px) of the edges crossing the middles of segments ``p``-``q`` (N, 2 each), measured
    along each segment's normal over ``half_length`` of its length either side: contrast (the mean of the
    profile's outer fifths, each side) over the steepest slope. NaN where the profile has no contrast."""
    import cv2

    if len(p) == 0:
        return np.zeros(0)
    d = q - p
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-9)[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    m = (p + q) / 2
    samples = 41
    t = np.linspace(-1.0, 1.0, samples)[None, :] * (half_length * length)[:, None]
    xs = (m[:, 0, None] + n[:, 0, None] * t).astype(np.float32)
    ys = (m[:, 1, None] + n[:, 1, None] * t).astype(np.float32)
    profiles = cv2.remap(gray.astype(np.float32), xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    step = 2 * half_length * length / (samples - 1)
    outer = samples // 5
    contrast = np.abs(profiles[:, -outer:].mean(axis=1) - profiles[:, :outer].mean(axis=1))
    slope = np.abs(np.diff(profiles, axis=1)).max(axis=1) / np.maximum(step, 1e-9)
    width = np.where(slope > 0, contrast / np.maximum(slope, 1e-12), np.nan)
    width[contrast < 0.5 * np.nanmedian(contrast)] = np.nan  # a shadowed, glared or hidden edge says nothing
    return width


def edge_width_px(gray: np.ndarray, board: Board, ids: np.ndarray, corners: np.ndarray) -> float:
    """A view's sharpness: the median width of its edges along the rows and along the columns, whichever
    is wider (px; lower is sharper). See the module's docstring."""
    half = _profile_half_length(board)
    widths = []
    for pairs in _edge_pairs(board, ids):
        if len(pairs) >= 3:
            w = edge_widths_px(gray, corners[pairs[:, 0]], corners[pairs[:, 1]], half)
            w = w[np.isfinite(w)]
            if len(w):
                widths.append(float(np.median(w)))
    return max(widths) if widths else math.inf


# ----------------------------------------------------------------------------------- the solve


@dataclass(frozen=True)
class CalibrationOptions:
    fix_aspect: bool = False  # CALIB_FIX_ASPECT_RATIO with fx/fy = 1

    @property
    def flag_names(self) -> tuple[str, ...]:
        return (FIX_ASPECT_RATIO,) if self.fix_aspect else ()


@dataclass(frozen=True, eq=False)
class Calibration:
    """The pinhole and plumb-bob model ``cv2.calibrateCamera`` found: ``K`` (3, 3), ``D`` (5,) k1 k2 p1 p2
    k3; the RMS reprojection error over every corner and per view (px); the standard deviations of fx, fy,
    cx, cy, k1, k2, p1, p2, k3 that OpenCV estimates from the residuals."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    rms_px: float
    view_rms_px: tuple[float, ...]
    std: tuple[float, ...]
    corners: int
    flags: tuple[str, ...]

    # the intrinsics by name, in px: fx, fy, cx, cy (fx and fy are focal lengths; cx, cy the principal point)
    fx = property(lambda self: float(self.K[0, 0]))
    fy = property(lambda self: float(self.K[1, 1]))
    cx = property(lambda self: float(self.K[0, 2]))
    cy = property(lambda self: float(self.K[1, 2]))


def solve(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    size: tuple[int, int],
    options: CalibrationOptions,
) -> Calibration:
    """``cv2.calibrateCamera`` (plumb bob, five coefficients) over the views' point lists; InputError
    when OpenCV cannot solve it or the result is not finite."""
    import cv2

    width, height = size
    flags = cv2.CALIB_FIX_ASPECT_RATIO if options.fix_aspect else 0
    K0 = np.eye(3)  # with FIX_ASPECT_RATIO, fx/fy is taken from here: 1
    obj = [np.asarray(o, np.float32).reshape(-1, 1, 3) for o in object_points]
    img = [np.asarray(i, np.float32).reshape(-1, 1, 2) for i in image_points]
    try:
        out = cv2.calibrateCameraExtended(obj, img, (width, height), K0, np.zeros(5), flags=flags)
    except cv2.error as e:
        reason = " ".join(str(e).split())[-200:]
        raise InputError(f"OpenCV could not calibrate from these views: {reason}") from None
    rms, K, D, _rvecs, _tvecs, std_intrinsics, _std_extrinsics, per_view = out
    D = np.asarray(D, np.float64).reshape(-1)[:5]
    if not (math.isfinite(rms) and np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
        raise InputError("the calibration did not converge (the views are too few or too alike)")
    std = [float(v) for v in np.asarray(std_intrinsics).reshape(-1)[:9]]
    if options.fix_aspect:
        std[0] = std[1]  # fx is fy times the fixed ratio: OpenCV reports 0 for it
    return Calibration(
        width, height, np.asarray(K, np.float64), D, float(rms),
        tuple(float(v) for v in np.asarray(per_view).reshape(-1)), tuple(std),
        sum(len(i) for i in img), options.flag_names,
    )  # fmt: skip


def calibrate(
    board: Board, detections: list[Detection], size: tuple[int, int], options: CalibrationOptions
) -> Calibration:
    """The camera from the views' board corners."""
    return solve([board.object_points(d.ids) for d in detections], [d.corners for d in detections], size, options)


def calibrate_markers(
    detector: BoardDetector, detections: list[Detection], size: tuple[int, int], options: CalibrationOptions
) -> Calibration | None:
    """ChArUco: a first calibration from the markers' corners alone (OpenCV's ``calibrateCameraAruco``
    step), or None when fewer than three views have markers enough or it fails."""
    pairs = [p for p in (detector.marker_points(d) for d in detections) if p is not None]
    if len(pairs) < 3:
        return None
    try:
        return solve([o for o, _ in pairs], [i for _, i in pairs], size, options)
    except InputError:
        return None


__all__ = [
    "Board",
    "BoardDetector",
    "Calibration",
    "CalibrationOptions",
    "Detection",
    "calibrate",
    "calibrate_markers",
    "edge_width_px",
    "edge_widths_px",
    "min_spacing_px",
    "parse_grid",
    "solve",
]
