"""``tellonav report``'s figures (PNG, matplotlib's Figure without pyplot: no display, nothing global).

Each ``*_figure`` function builds one figure from the report's series and :func:`save` writes it. Space
is drawn with equal axes (from above and in 3-D), in the world frame, metres; time in seconds since the
flight's start (``t0_ns``, the first video frame). Marker ids and hand-offs are labelled on the figures.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tellonav.errors import ConfigError
from tellonav.tools.eval_plot import ERROR_COLOUR, ESTIMATE_COLOUR, TRUTH_COLOUR
from tellonav.tools.report import ControlSeries, Handoff, MapMarker, SigmaSeries, anchor_ids
from tellonav.tools.trajectory import NS_PER_S

AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")  # x, y, z
HANDOFF_COLOUR = "#7b3294"
DPI = 110


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=DPI, layout="constrained")


def save(fig: Any, path: Path) -> None:
    try:
        fig.savefig(path)
    except OSError as e:
        raise ConfigError(f"--out: cannot write {path}: {e.strerror or e}") from None


def _seconds(stamps_ns: np.ndarray, t0_ns: int) -> np.ndarray:
    return (np.asarray(stamps_ns, dtype=np.int64) - t0_ns) / NS_PER_S


def _markers_top(ax: Any, markers: Sequence[MapMarker]) -> None:
    for k in markers:
        c = k.corners_world()
        ax.fill(c[:, 0], c[:, 1], facecolor="#f2f2f2", edgecolor="black", lw=1.0, zorder=1)
        centre, *tips = k.axes_world(k.size_m * 0.6)
        for tip, colour in zip(tips[:2], AXIS_COLOURS, strict=False):
            ax.annotate("", tip[:2], centre[:2], arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.0}, zorder=2)
        ax.annotate(
            str(k.marker_id),
            (c[:, 0].max(), c[:, 1].max()),
            xytext=(2, 2),
            textcoords="offset points",
            fontsize=8,
            fontweight="bold",
            zorder=5,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
        )


def _markers_3d(ax: Any, markers: Sequence[MapMarker]) -> None:
    for k in markers:
        c = k.corners_world()
        loop = np.vstack([c, c[:1]])
        ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color="black", lw=1.0)
        centre, *tips = k.axes_world(k.size_m * 0.8)
        for tip, colour in zip(tips, AXIS_COLOURS, strict=True):
            ax.plot(*np.stack([centre, tip]).T, color=colour, lw=1.0)
        ax.text(*(c.max(axis=0) + [0, 0, 0.02]), str(k.marker_id), fontsize=7, fontweight="bold")


def _equal_3d(ax: Any, points: np.ndarray) -> None:
    """Equal scale on x, y and z: each axis spans its data (z from the floor), the box shaped to match."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    lo[2] = min(lo[2], 0.0)
    pad = 0.05 * max(float((hi - lo).max()), 0.2)
    lo, hi = lo - pad, hi + pad
    hi[2] = max(hi[2], lo[2] + 0.3)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo), zoom=0.9)  # zoom: room for the z label


def trajectory_figure(
    estimate_m: np.ndarray | None,
    truth_m: np.ndarray | None,
    markers: Sequence[MapMarker],
    *,
    title: str,
    markers_label: str,
    estimate_label: str = "SLAM estimate",
) -> Any:
    """The path from above and in 3-D (equal axes) with the markers: outline, axes (x red, y green, z blue)
    and id; ``estimate_m`` and ``truth_m`` (N, 3) world positions (m)."""
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401 - registers the 3d projection

    fig = _figure((14, 6.4))
    top = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    _markers_top(top, markers)
    _markers_3d(ax3, markers)
    points = [k.corners_world() for k in markers]
    # the same on both: from above the first two columns, in 3-D all three
    for ax, dims, ms in ((top, 2, 3.0), (ax3, 3, 2.0)):
        if truth_m is not None:
            ax.plot(*truth_m[:, :dims].T, color=TRUTH_COLOUR, lw=1.4, zorder=3, label="truth")
        if estimate_m is not None:
            # dots: a line would draw every jump of a flipped pose across the picture (as tellonav eval)
            ax.plot(
                *estimate_m[:, :dims].T, ".", color=ESTIMATE_COLOUR, ms=ms, alpha=0.7, zorder=4, label=estimate_label
            )
    if truth_m is not None:
        points.append(truth_m)
    if estimate_m is not None:
        points.append(estimate_m)
    first = truth_m if truth_m is not None else estimate_m
    if first is not None and len(first):
        top.plot(*first[0, :2], "o", color=TRUTH_COLOUR, ms=6, zorder=6)
        top.annotate("start", first[0, :2], xytext=(6, -12), textcoords="offset points", fontsize=9)
    top.plot([], [], "s", mfc="#f2f2f2", mec="black", label=markers_label)
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title("from above (world frame)", fontsize=11)
    top.grid(True, alpha=0.3)
    top.legend(loc="best", fontsize=9)
    if points:
        _equal_3d(ax3, np.vstack(points))
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("3-D, equal axes (marker axes: x red, y green, z blue)", fontsize=11)
    ax3.view_init(elev=28, azim=-60)
    fig.suptitle(title, fontsize=12)
    return fig


def _handoff_lines(axes: Sequence[Any], handoffs: Sequence[Handoff], t0_ns: int, label_axis: Any) -> None:
    """A dashed vertical line at each hand-off on every axis, its marker id on top of ``label_axis``."""
    for h in handoffs:
        t = (h.stamp_ns - t0_ns) / NS_PER_S
        for ax in axes:
            ax.axvline(t, color=HANDOFF_COLOUR, ls="--", lw=0.9, alpha=0.8)
        text = f"→{h.marker_id}" if h.kind == "handoff" else f"end {h.marker_id}"
        label_axis.annotate(
            text,
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, 2),
            textcoords="offset points",
            fontsize=8,
            color=HANDOFF_COLOUR,
            fontweight="bold",
        )


def errors_figure(
    t_s: np.ndarray,
    errors_m: np.ndarray,
    axis_errors_m: np.ndarray,
    heading_deg: np.ndarray,
    *,
    rmse_m: float,
    title: str,
    handoffs: Sequence[Handoff] = (),
    t0_ns: int = 0,
) -> Any:
    """Position error (its norm and per axis, m) and heading error (deg) of the estimate over time."""
    fig = _figure((12, 7))
    pos, head = fig.subplots(2, 1, sharex=True)
    # in cm: a SLAM's errors are a few of them, and 0.0075 m reads worse than 0.75 cm
    pos.plot(t_s, 100 * errors_m, color=ERROR_COLOUR, lw=1.2, label="|error|")
    for i, name in enumerate("xyz"):
        pos.plot(t_s, 100 * axis_errors_m[:, i], color=AXIS_COLOURS[i], lw=0.8, alpha=0.8, label=f"{name} error")
    pos.axhline(100 * rmse_m, color="#b2182b", ls=":", lw=1.2, label=f"RMSE {rmse_m * 100:.1f} cm")
    pos.axhline(0, color="black", lw=0.5)
    pos.set_ylabel("position error (cm)")
    pos.set_title("position: estimate minus truth, world axes", fontsize=11, pad=14)
    pos.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8)
    head.plot(t_s, heading_deg, color=ERROR_COLOUR, lw=1.0)
    head.axhline(0, color="black", lw=0.5)
    head.set_ylabel("heading error (deg)")
    head.set_xlabel("time since the flight's start (s)")
    head.set_title("heading (yaw about world z): estimate minus truth", fontsize=11, pad=14)
    for ax in (pos, head):
        ax.grid(True, alpha=0.3)
    if len(t_s):
        head.set_xlim(float(t_s[0]), max(float(t_s[-1]), float(t_s[0]) + 1e-3))
    _handoff_lines((pos, head), handoffs, t0_ns, pos)
    fig.suptitle(title, fontsize=12)
    return fig


def markers_figure(
    markers: Sequence[MapMarker], sigma: Sequence[SigmaSeries], *, t0_ns: int, title: str, note: str | None
) -> Any:
    """Each marker's position 1-sigma along world x, y, z (mm) in the last map, and its largest axis over the
    flight; ``note`` instead (written in the figure) when the map has no covariance."""
    fig = _figure((13, 5.5))
    bars, over = fig.subplots(1, 2, width_ratios=[1.2, 1])
    with_cov = [k for k in markers if k.sigma_world_m is not None]
    if not with_cov:
        for ax in (bars, over):
            ax.set_axis_off()
        fig.text(0.5, 0.5, note or "no marker covariance in this log", ha="center", va="center", fontsize=18, wrap=True)
        fig.suptitle(title, fontsize=12)
        return fig
    anchors = set(anchor_ids(tuple(with_cov)))
    x = np.arange(len(with_cov))
    width = 0.27
    for i, name in enumerate("xyz"):
        values = [1000 * float(k.sigma_world_m[i]) for k in with_cov if k.sigma_world_m is not None]
        bars.bar(x + (i - 1) * width, values, width, color=AXIS_COLOURS[i], label=f"σ {name}")
    for j, k in enumerate(with_cov):
        if k.marker_id in anchors:
            bars.annotate("anchor\n≈ 0", (j, 0), xytext=(0, 3), textcoords="offset points", ha="center", fontsize=8)
    bars.set_xticks(x, [str(k.marker_id) for k in with_cov])
    bars.set_xlabel("marker id")
    bars.set_ylabel("position 1-σ (mm)")
    bars.set_title("in the last map, along world x, y, z (relative to the graph's anchor)", fontsize=11)
    bars.grid(True, axis="y", alpha=0.3)
    bars.legend(fontsize=9)
    # the anchor's ~0 would stretch the log axis over decades nobody needs: it is named in the title instead
    shown = [s for s in sigma if s.marker_id not in anchors]
    cmap = _colours(len(shown))
    for s, colour in zip(shown, cmap, strict=True):
        t = _seconds(s.stamps_ns, t0_ns)
        over.plot(t, 1000 * s.sigma_m.max(axis=1), "-", color=colour, lw=1.2, label=str(s.marker_id))
        over.annotate(
            str(s.marker_id),
            (t[-1], 1000 * s.sigma_m[-1].max()),
            xytext=(3, 0),
            textcoords="offset points",
            fontsize=8,
            color=colour,
            va="center",
        )
    over.set_yscale("log")
    over.set_xlabel("time since the flight's start (s)")
    over.set_ylabel("largest position 1-σ (mm, log)")
    left_out = f" (anchor {', '.join(map(str, sorted(anchors)))} left out)" if anchors else ""
    over.set_title(f"over the flight, each map{left_out}", fontsize=11)
    over.grid(True, which="both", alpha=0.3)
    over.legend(title="marker", fontsize=8, ncols=2 if len(shown) > 8 else 1)
    fig.suptitle(title, fontsize=12)
    return fig


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab20" if n > 10 else "tab10"]
    return [cmap(i % cmap.N) for i in range(n)]


def control_figure(control: ControlSeries, handoffs: Sequence[Handoff], *, t0_ns: int, title: str) -> Any:
    """The controller's error over time: x, y, z (m) and yaw (deg), target minus marker in the camera frame
    (the thesis's), with a dashed line and the new target's id at each hand-off."""
    fig = _figure((12, 8.5))
    axes = fig.subplots(4, 1, sharex=True)
    axes[0].set_title(" ", pad=6)  # room above the first axis for the hand-offs' ids
    t = _seconds(control.stamps_ns, t0_ns)
    names = ("x error (m)", "y error (m)", "z error (m)", "yaw error (deg)")
    for i, (ax, name) in enumerate(zip(axes, names, strict=True)):
        # steps: each status holds until the next, so a hand-off's jump sits on its line
        ax.plot(t, control.error[:, i], color=AXIS_COLOURS[i] if i < 3 else "#444444", lw=1.0, drawstyle="steps-post")
        ax.axhline(0, color="black", lw=0.5)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time since the flight's start (s)")
    if len(t):
        axes[-1].set_xlim(float(t[0]), max(float(t[-1]), float(t[0]) + 1e-3))
    _handoff_lines(axes, handoffs, t0_ns, axes[0])
    fig.suptitle(title + "  (dashed: hand-off to the marker named on top)", fontsize=12)
    return fig


__all__ = ["control_figure", "errors_figure", "markers_figure", "save", "trajectory_figure"]
