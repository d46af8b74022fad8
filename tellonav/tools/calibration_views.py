"""Which views of a calibration board to calibrate with. Pure (numpy and OpenCV's homography fit).

In this order:

1. **Blurred.** A view whose board edges (:func:`tellonav.tools.calibration.edge_width_px`) are wider than
   ``blur_ratio`` times the reference width is rejected. The reference is the 25th percentile of all
   views' widths, the sharp end of this set, so the threshold follows the camera, the lens, the board's
   print and the compression, not a number tuned to one set; a set that is all equally soft keeps all.
2. **Near-duplicates.** Going from the sharpest view to the softest, a view whose board lies where a
   view already kept has it is rejected: the board's four outer corners, placed by a homography fitted
   to the view's corners (so partial ChArUco views compare too), move on average less than
   ``min_difference`` of the image diagonal (a chessboard, which OpenCV may number from either end, is
   compared under each numbering). Such a view adds weight to one pose and nothing else.
3. **Too many.** Beyond ``max_views``, the most varied views are kept (farthest-point: from the sharpest,
   each next one the view farthest from all those chosen), the others are rejected as too alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tellonav.config import Range
from tellonav.errors import ConfigError
from tellonav.tools.calibration import Board, Detection

BLUR_RATIO = Range(1.0, 100.0, "", lo_open=True)
MIN_DIFFERENCE = Range(0.0, 1.0, "of the image diagonal")
MAX_VIEWS = Range(1, 10_000, "views", integer=True)
SHARP_PERCENTILE = 25.0


@dataclass(frozen=True)
class SelectionOptions:
    blur_ratio: float = 1.5
    min_difference: float = 0.01
    max_views: int = 40

    def __post_init__(self) -> None:
        for name, value, within in (
            ("--blur-ratio", self.blur_ratio, BLUR_RATIO),
            ("--min-difference", self.min_difference, MIN_DIFFERENCE),
            ("--max-views", self.max_views, MAX_VIEWS),
        ):
            if value not in within:
                raise ConfigError(f"{name} {within.requirement()}, got {value}")


@dataclass(frozen=True)
class Rejection:
    view: int  # index into the views given
    kind: str  # blurred, duplicate, surplus
    reason: str


@dataclass(frozen=True)
class Selection:
    kept: tuple[int, ...]  # indices into the views given, in their order
    rejected: tuple[Rejection, ...]  # in the views' order
    reference_width_px: float
    blur_limit_px: float

    def count(self, kind: str) -> int:
        return sum(r.kind == kind for r in self.rejected)


def board_outline_px(board: Board, detection: Detection) -> np.ndarray:
    """Where the board's four outer inner corners lie in the picture (4, 2), by a homography from the
    board plane fitted to the detected corners."""
    import cv2

    src = board.corner_xy(detection.ids).astype(np.float64)
    H, _ = cv2.findHomography(src, detection.corners.astype(np.float64), 0)
    if H is None:  # degenerate (collinear) corners: their extent stands in
        lo, hi = detection.corners.min(axis=0), detection.corners.max(axis=0)
        return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    out = cv2.perspectiveTransform(board.outline_xy().reshape(-1, 1, 2).astype(np.float64), H)
    return np.asarray(out, np.float64).reshape(4, 2)


def outline_distance(board: Board, a: np.ndarray, b: np.ndarray, diagonal_px: float) -> float:
    """Mean distance between two views' board outlines (4, 2), as a fraction of the image diagonal,
    under the board's least-different numbering."""
    return min(float(np.linalg.norm(a - b[list(order)], axis=1).mean()) for order in board.symmetries()) / diagonal_px


def select_views(
    board: Board,
    detections: list[Detection],
    size: tuple[int, int],
    options: SelectionOptions,
    labels: list[str] | None = None,
) -> Selection:
    """Choose among ``detections`` (one per view, all of pictures ``size`` = (width, height)); ``labels``
    name the views in the reasons (default: their indices)."""
    n = len(detections)
    names = labels if labels is not None else [str(i) for i in range(n)]
    if n == 0:
        return Selection((), (), math.nan, math.nan)
    diagonal = math.hypot(*size)
    widths = np.array([d.edge_width_px for d in detections], dtype=np.float64)
    finite = widths[np.isfinite(widths)]
    reference = float(np.percentile(finite, SHARP_PERCENTILE)) if finite.size else math.inf
    limit = options.blur_ratio * reference
    rejected: dict[int, Rejection] = {}
    for i, w in enumerate(widths):
        if not w <= limit:
            rejected[i] = Rejection(
                i,
                "blurred",
                f"blurred: its board edges are {w:.2f} px wide, over {options.blur_ratio:g} x {reference:.2f} px "
                f"(the sharper views' width) = {limit:.2f} px",
            )
    outlines = [board_outline_px(board, d) for d in detections]
    order = sorted((i for i in range(n) if i not in rejected), key=lambda i: (widths[i], i))
    kept: list[int] = []
    for i in order:
        if kept:
            distances = [outline_distance(board, outlines[i], outlines[k], diagonal) for k in kept]
            j = int(np.argmin(distances))
            if distances[j] < options.min_difference:
                rejected[i] = Rejection(
                    i,
                    "duplicate",
                    f"near-duplicate of {names[kept[j]]}: the board is {100 * distances[j]:.2f} % of the image "
                    f"diagonal from it, under --min-difference {100 * options.min_difference:g} %",
                )
                continue
        kept.append(i)
    if len(kept) > options.max_views:
        chosen = [kept[0]]
        nearest = np.array([outline_distance(board, outlines[k], outlines[kept[0]], diagonal) for k in kept])
        taken = np.zeros(len(kept), dtype=bool)
        taken[0] = True
        while len(chosen) < options.max_views:
            j = int(np.argmax(np.where(taken, -np.inf, nearest)))
            chosen.append(kept[j])
            taken[j] = True
            new = np.array([outline_distance(board, outlines[k], outlines[kept[j]], diagonal) for k in kept])
            nearest = np.minimum(nearest, new)
        for k, i in enumerate(kept):
            if not taken[k]:
                rejected[i] = Rejection(
                    i,
                    "surplus",
                    f"beyond --max-views {options.max_views}: within {100 * nearest[k]:.2f} % of the image diagonal "
                    "of a view kept (the most varied views are kept)",
                )
        kept = chosen
    return Selection(tuple(sorted(kept)), tuple(rejected[i] for i in sorted(rejected)), reference, limit)


__all__ = [
    "Rejection",
    "Selection",
    "SelectionOptions",
    "board_outline_px",
    "outline_distance",
    "select_views",
]
