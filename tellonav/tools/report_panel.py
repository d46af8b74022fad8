"""The drawings of ``tellonav report``'s video, pure: images in, images out (OpenCV's drawing, no I/O).

- :class:`PanelView`: an orthographic view of the world (equal scale on every axis, from an azimuth and an
  elevation), fitted once to the flight; :func:`panel_background` draws what does not move (floor grid,
  world axes, the markers with their outline, axes and id, the whole path faintly) and
  :func:`draw_panel` draws on a copy of it the path so far, the drone and the target marker. Projecting
  a few thousand points with numpy and drawing them with OpenCV costs a few milliseconds a frame, where
  matplotlib would cost tens.
- :func:`draw_marks`: a camera picture with its detected markers outlined and labelled, the controller's
  target marker highlighted.

Colours are BGR. Positions in the world frame, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from tellonav.geometry import Transform
from tellonav.tools.report import FrameMarks, MapMarker

WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
GRID = (225, 225, 225)
FAINT_PATH = (200, 200, 200)
ESTIMATE = (2, 95, 217)  # #d95f02, as the figures
SHADOW = (150, 190, 245)  # the path's shadow on the floor: a pale orange
TRUTH = (60, 60, 60)
TARGET = (200, 0, 200)
MARK = (40, 200, 40)
AXIS_COLOURS = ((0, 0, 220), (0, 160, 0), (220, 80, 0))  # x red, y green, z blue
FONT = cv2.FONT_HERSHEY_SIMPLEX
GRID_STEP_M = 0.5


@dataclass(frozen=True, eq=False)
class PanelView:
    """Orthographic projection onto a ``width`` x ``height`` image: the viewer looks from ``azimuth_rad``
    (about world z, from x) and ``elevation_rad`` above the floor; ``centre_m`` lands on ``centre_px`` and
    one metre is ``px_per_m`` pixels along every axis."""

    width: int
    height: int
    azimuth_rad: float
    elevation_rad: float
    centre_m: np.ndarray
    centre_px: tuple[float, float]
    px_per_m: float
    floor_z_m: float = 0.0  # where the grid and the path's shadow lie

    @property
    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """(right, up): the world directions of the image's x and (upward) y."""
        az, el = self.azimuth_rad, self.elevation_rad
        toward_viewer = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        right = np.array([-math.sin(az), math.cos(az), 0.0])
        return right, np.cross(toward_viewer, right)

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 2) float pixel coordinates of world points (N, 3)."""
        right, up = self.basis
        d = np.asarray(points_m, dtype=np.float64).reshape(-1, 3) - self.centre_m
        return np.stack(
            [self.centre_px[0] + self.px_per_m * (d @ right), self.centre_px[1] - self.px_per_m * (d @ up)], axis=1
        )

    def pixels(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 2) int32 pixel coordinates, as OpenCV draws them."""
        return np.rint(self.project(points_m)).astype(np.int32)


def fit_view(
    points_m: np.ndarray,
    width: int,
    height: int,
    *,
    azimuth_rad: float = math.radians(-60),
    elevation_rad: float = math.radians(35),
    margin_px: int = 40,
    top_px: int = 50,
) -> PanelView:
    """The view that shows every point (N, 3) within the image, ``top_px`` left free for the title."""
    pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    probe = PanelView(width, height, azimuth_rad, elevation_rad, np.zeros(3), (0.0, 0.0), 1.0)
    uv = probe.project(pts) if len(pts) else np.zeros((1, 2))
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    span = np.maximum(hi - lo, 1e-3)
    room = np.array([width - 2 * margin_px, height - 2 * margin_px - top_px], dtype=np.float64)
    scale = float(min(room / span))
    right, up = probe.basis
    mid = (lo + hi) / 2  # the image point (in metres of the probe) at the centre of the free area
    centre_m = mid[0] * right - mid[1] * up
    floor_z = float(min(0.0, pts[:, 2].min())) if len(pts) else 0.0
    return PanelView(
        width, height, azimuth_rad, elevation_rad, centre_m, (width / 2, top_px + (height - top_px) / 2), scale, floor_z
    )


def put_text(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    scale: float,
    colour: tuple[int, int, int],
    thickness: int = 1,
    box: bool = False,
) -> None:
    if box:
        (w, h), base = cv2.getTextSize(text, FONT, scale, thickness)
        x, y = org
        cv2.rectangle(img, (x - 2, y - h - 3), (x + w + 2, y + base), WHITE, -1)
    cv2.putText(img, text, org, FONT, scale, colour, thickness, cv2.LINE_AA)


def _floor_grid(img: np.ndarray, view: PanelView, lo: np.ndarray, hi: np.ndarray, floor_z: float) -> None:
    xs = np.arange(math.floor(lo[0] / GRID_STEP_M), math.ceil(hi[0] / GRID_STEP_M) + 1) * GRID_STEP_M
    ys = np.arange(math.floor(lo[1] / GRID_STEP_M), math.ceil(hi[1] / GRID_STEP_M) + 1) * GRID_STEP_M
    for x in xs:
        a, b = view.pixels(np.array([[x, ys[0], floor_z], [x, ys[-1], floor_z]]))
        cv2.line(img, tuple(a), tuple(b), GRID, 1, cv2.LINE_AA)
    for y in ys:
        a, b = view.pixels(np.array([[xs[0], y, floor_z], [xs[-1], y, floor_z]]))
        cv2.line(img, tuple(a), tuple(b), GRID, 1, cv2.LINE_AA)


def draw_marker(
    img: np.ndarray,
    view: PanelView,
    marker: MapMarker,
    *,
    colour: tuple[int, int, int] = BLACK,
    thickness: int = 1,
    label: bool = True,
) -> None:
    """The marker's square outline, its x/y/z axes (red, green, blue; half its side long) and its id."""
    corners = view.pixels(marker.corners_world())
    cv2.fillPoly(img, [corners], (245, 245, 245), cv2.LINE_AA)
    cv2.polylines(img, [corners], True, colour, thickness, cv2.LINE_AA)
    centre, *tips = view.pixels(marker.axes_world(marker.size_m / 2))
    for tip, c in zip(tips, AXIS_COLOURS, strict=True):
        cv2.line(img, tuple(centre), tuple(tip), c, 1, cv2.LINE_AA)
    if label:
        x = corners[:, 0].max()
        put_text(img, str(marker.marker_id), (int(x) + 3, int(corners[:, 1].min()) + 2), 0.45, colour)


def _axes_gizmo(img: np.ndarray, view: PanelView, length_px: float = 32.0) -> None:
    """The world's x, y, z directions in the lower right corner (not at the origin, where they would hide
    the origin marker)."""
    right, up = view.basis
    o = np.array([view.width - 60.0, view.height - 50.0])
    for axis, c, name in zip(np.eye(3), AXIS_COLOURS, "xyz", strict=True):
        d = np.array([axis @ right, -(axis @ up)])
        tip = o + length_px * d
        a, b = tuple(np.rint(o).astype(int)), tuple(np.rint(tip).astype(int))
        cv2.arrowedLine(img, a, b, c, 2, cv2.LINE_AA, tipLength=0.25)
        put_text(img, name, (b[0] + 3, b[1] + 4), 0.45, c)


def panel_background(
    view: PanelView,
    markers: tuple[MapMarker, ...],
    path_m: np.ndarray,
    *,
    title: str,
    truth_m: np.ndarray | None = None,
    label: str = "SLAM estimate",
) -> np.ndarray:
    """What the panel shows at every frame: floor grid (0.5 m) under the path and the markers, world axes at
    the lower right, the markers, the whole path (and truth) in a faint colour, the title and a legend."""
    img = np.full((view.height, view.width, 3), 255, np.uint8)
    pts = [np.asarray(path_m, dtype=np.float64).reshape(-1, 3)]
    pts += [k.corners_world() for k in markers]
    if truth_m is not None:
        pts.append(np.asarray(truth_m, dtype=np.float64).reshape(-1, 3))
    every = np.vstack([*pts, np.zeros((1, 3))])
    _floor_grid(img, view, every.min(axis=0), every.max(axis=0), view.floor_z_m)
    _axes_gizmo(img, view)
    if truth_m is not None and len(truth_m) > 1:
        cv2.polylines(img, [view.pixels(truth_m)], False, (215, 215, 215), 1, cv2.LINE_AA)
    if len(path_m) > 1:
        cv2.polylines(img, [view.pixels(path_m)], False, FAINT_PATH, 1, cv2.LINE_AA)
    for k in markers:
        draw_marker(img, view, k)
    put_text(img, title, (10, 22), 0.5, BLACK)
    legend = f"orange: {label} so far (pale: on the floor)   grey: whole path   grid {GRID_STEP_M:g} m"
    put_text(img, legend + ("   dark: truth" if truth_m is not None else ""), (10, 42), 0.4, (90, 90, 90))
    return img


def draw_panel(
    background: np.ndarray,
    view: PanelView,
    path_m: np.ndarray,
    world_T_body: Transform | None,
    *,
    truth_m: np.ndarray | None = None,
    target: MapMarker | None = None,
    caption: str = "",
) -> np.ndarray:
    """A copy of ``background`` with the path so far (N, 3) and its shadow on the floor, the truth so far, the
    drone (a dot, its heading 0.15 m, a line down to the floor) and the ``target`` marker outlined thick;
    ``caption`` at the bottom. The shadow and the drop line say where over the floor the path is, which an
    orthographic view alone leaves ambiguous with height."""
    img = background.copy()
    if target is not None:
        draw_marker(img, view, target, colour=TARGET, thickness=3)
    if len(path_m) > 1:
        shadow = np.array(path_m, dtype=np.float64)
        shadow[:, 2] = view.floor_z_m
        cv2.polylines(img, [view.pixels(shadow)], False, SHADOW, 1, cv2.LINE_AA)
    if truth_m is not None and len(truth_m) > 1:
        cv2.polylines(img, [view.pixels(truth_m)], False, TRUTH, 1, cv2.LINE_AA)
    if len(path_m) > 1:
        cv2.polylines(img, [view.pixels(path_m)], False, ESTIMATE, 2, cv2.LINE_AA)
    if world_T_body is not None:
        foot = np.array([[world_T_body.t[0], world_T_body.t[1], view.floor_z_m]])
        cv2.line(img, tuple(view.pixels(world_T_body.t)[0]), tuple(view.pixels(foot)[0]), SHADOW, 1, cv2.LINE_AA)
        body, nose = view.pixels(world_T_body.apply(np.array([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0]])))
        cv2.line(img, tuple(body), tuple(nose), ESTIMATE, 2, cv2.LINE_AA)
        cv2.circle(img, tuple(body), 5, ESTIMATE, -1, cv2.LINE_AA)
    if caption:
        put_text(img, caption, (10, view.height - 12), 0.5, BLACK)
    return img


def draw_marks(image: np.ndarray, marks: FrameMarks | None, target_id: int | None, scale: float = 1.0) -> None:
    """Outline each detected marker (green, its id beside it) on ``image`` in place, the controller's
    target thick and magenta, labelled "target"; ``scale``: the image's size over the detections' pixels."""
    if marks is None:
        return
    for mark in marks.marks:
        pts = np.rint(mark.corners_px * scale).astype(np.int32)
        is_target = mark.marker_id == target_id
        colour = TARGET if is_target else MARK
        cv2.polylines(image, [pts], True, colour, 4 if is_target else 2, cv2.LINE_AA)
        cv2.circle(image, tuple(pts[0]), 4, colour, -1, cv2.LINE_AA)  # the top-left corner: which way up
        label = f"{mark.marker_id} target" if is_target else str(mark.marker_id)
        x, y = pts[:, 0].min(), pts[:, 1].min() - 6
        put_text(image, label, (int(x), int(max(y, 14))), 0.6, colour, 2, box=True)


__all__ = ["PanelView", "draw_marker", "draw_marks", "draw_panel", "fit_view", "panel_background", "put_text"]
