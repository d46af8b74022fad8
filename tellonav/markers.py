"""ArUco dictionaries and marker geometry. Pure.

Marker frame ``marker<id>``: origin at the marker's centre, x to the right and y up along the printed
image, z out of its face. Corners come in OpenCV's order: top-left, top-right, bottom-right, bottom-left.
"""

from __future__ import annotations

import functools

import numpy as np

from tellonav.errors import ConfigError

# Names cv2.aruco knows; resolved lazily so importing this module does not load OpenCV.
_DICT_NAMES = tuple(
    f"DICT_{b}X{b}_{n}" for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)
) + (
    "DICT_ARUCO_ORIGINAL",
    "DICT_APRILTAG_16h5",
    "DICT_APRILTAG_25h9",
    "DICT_APRILTAG_36h10",
    "DICT_APRILTAG_36h11",
    "DICT_ARUCO_MIP_36h12",
)


def dictionary_names() -> tuple[str, ...]:
    return _DICT_NAMES


def check_dictionary(name: str) -> str:
    if name not in _DICT_NAMES:
        raise ConfigError(f"unknown dictionary {name!r}; known: {', '.join(_DICT_NAMES)}")
    return name


@functools.cache
def aruco_dictionary(name: str):  # -> cv2.aruco.Dictionary
    import cv2

    check_dictionary(name)
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def dictionary_size(name: str) -> int:
    return int(aruco_dictionary(name).bytesList.shape[0])


def marker_corners(size_m: float) -> np.ndarray:
    """The four corners (4, 3) in the marker frame, OpenCV order, metres."""
    h = size_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def marker_image(name: str, marker_id: int, side_px: int, quiet_zone_cells: float = 1.0) -> np.ndarray:
    """The printed marker (uint8, white quiet zone around it) as a square image of side ``side_px``.

    The marker proper (black border included) fills ``side_px * n / (n + 2 * quiet_zone_cells)``
    where n is the marker's cell count including its border.
    """
    import cv2

    d = aruco_dictionary(name)
    cells = d.markerSize + 2
    total_cells = cells + 2 * quiet_zone_cells
    inner = round(side_px * cells / total_cells)
    img = cv2.aruco.generateImageMarker(d, marker_id, inner, borderBits=1)
    pad = (side_px - inner) // 2
    out = np.full((side_px, side_px), 255, np.uint8)
    out[pad : pad + inner, pad : pad + inner] = img
    return out
