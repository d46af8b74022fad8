"""The camera file a calibration becomes: the layout of ``config/cameras/`` (ROS camera_info YAML, as
``tellonav.camera.load_camera`` reads it), with a comment header saying how it was made and, when given,
the camera's mount on the body (``body_T_cam``). Pure: builds the text; the command writes it.

The projection matrix is ``[K | 0]`` and the rectification the identity, as in ``config/cameras/tello.yaml``
(a single camera, its pictures not rectified).
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass

import numpy as np

from tellonav.tools.calibration import Calibration

HEADER_WIDTH = 110


@dataclass(frozen=True)
class Mount:
    """How the camera sits on the body (see :mod:`tellonav.camera`): its centre in the body frame and
    either its downward tilt or roll, pitch and yaw; ``source`` says where it came from, for the header."""

    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_down_deg: float | None = 0.0
    rpy_deg: tuple[float, float, float] | None = None
    source: str = ""


def _fixed(v: float, decimals: int) -> str:
    # fixed notation: PyYAML reads 1e-05 (no dot) as text, not a number
    text = f"{float(v):.{decimals}f}"
    if "." in text:
        text = text.rstrip("0")
        text = text + "0" if text.endswith(".") else text
    return "0.0" if text in ("-0.0", "-0") else text


def _row(values: np.ndarray | list[float] | tuple[float, ...], decimals: int) -> str:
    return "[" + ", ".join(_fixed(v, decimals) for v in np.asarray(values, np.float64).reshape(-1)) + "]"


def header_lines(
    *,
    made: str,
    input_text: str,
    board_text: str,
    used: list[str],
    rejected: list[str],
    calibration: Calibration,
    view_errors: list[str],
    mount_text: str,
) -> list[str]:
    """The comment header (without ``# ``): what was calibrated from what, how well, and when."""
    c = calibration
    std = c.std
    flags = ", ".join(c.flags) if c.flags else "none"
    lines = [
        f"Made by `tellonav calibrate` on {made}.",
        f"Input: {input_text}",
        f"Board: {board_text}",
        f"Model: pinhole with plumb_bob distortion (k1 k2 p1 p2 k3); OpenCV calibrateCamera flags: {flags}",
        f"Views used ({len(used)}): {', '.join(used)}",
        f"Views rejected ({len(rejected)}): {'; '.join(rejected) if rejected else 'none'}",
        f"RMS reprojection error {c.rms_px:.4f} px over {c.corners} corners; per view (px): {', '.join(view_errors)}",
        f"Standard deviations (px): fx {std[0]:.3g}, fy {std[1]:.3g}, cx {std[2]:.3g}, cy {std[3]:.3g}",
        f"body_T_cam: {mount_text}",
    ]
    out: list[str] = []
    for line in lines:
        out += textwrap.wrap(line, HEADER_WIDTH, subsequent_indent="  ", break_on_hyphens=False) or [""]
    return out


def camera_yaml(calibration: Calibration, name: str, header: list[str], mount: Mount | None) -> str:
    """The camera file's text."""
    c = calibration
    K = np.asarray(c.K, np.float64)
    P = np.hstack([K, np.zeros((3, 1))])
    lines = [f"# {h}".rstrip() for h in header]
    lines += [
        f"image_width: {c.width}",
        f"image_height: {c.height}",
        f"camera_name: {_name(name)}",
        "camera_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_row(K, 6)}",
        "distortion_model: plumb_bob",
        "distortion_coefficients:",
        "  rows: 1",
        f"  cols: {len(c.D)}",
        f"  data: {_row(c.D, 9)}",
        "rectification_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_row(np.eye(3), 1)}",
        "projection_matrix:",
        "  rows: 3",
        "  cols: 4",
        f"  data: {_row(P, 6)}",
    ]
    if mount is not None:
        lines += ["# tellonav: how the camera sits on the body (x forward, y left, z up).", "body_T_cam:"]
        lines.append(f"  translation_m: {_row(mount.translation_m, 6)}")
        if mount.rpy_deg is not None:
            lines.append(f"  rpy_deg: {_row(mount.rpy_deg, 6)}")
        else:
            lines.append(f"  tilt_down_deg: {_fixed(mount.tilt_down_deg or 0.0, 6)}")
    return "\n".join(lines) + "\n"


def _name(name: str) -> str:
    """A camera name as a plain YAML scalar (quoted when it would not read back as the same text)."""
    plain = name and all(ch.isalnum() or ch in "_-." for ch in name) and not name[0].isdigit()
    if plain and name.lower() not in ("true", "false", "yes", "no", "on", "off", "null", "none", "~"):
        return name
    return '"' + name.replace("\\", "\\\\").replace('"', '\\"') + '"'


__all__ = ["Mount", "camera_yaml", "header_lines"]
