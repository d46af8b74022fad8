"""Exports of a marker map to other tools' formats, and readers for the round trip. Pure: text in, text out.

All poses are ``world_T_marker`` (the map frame is tellonav's ``world``); the marker frame is ArUco's
(origin at the centre, x right, y up along the printed image, z out of the face), which is also the tag
frame of TagSLAM and of fiducial_slam / aruco_detect, so no axis change is needed.

Formats:

``aruco``  ArUco MarkerMap YAML as MarkerMapper and UcoSLAM read it with ``cv::FileStorage``::

        %YAML:1.0
        ---
        aruco_bc_dict: "ARUCO_MIP_36h12"
        aruco_bc_nmarkers: 2
        aruco_bc_mInfoType: 1                  # 1 = corners in metres
        aruco_bc_markers:
           - { id: 1, corners: [ [x, y, z], [x, y, z], [x, y, z], [x, y, z] ] }

    The corners are the marker's in the map frame, ArUco order TL, TR, BR, BL. OpenCV dictionary names
    are mapped to the ArUco library's where it has one (DICT_ARUCO_MIP_36h12 -> ARUCO_MIP_36h12,
    DICT_APRILTAG_36h11 -> TAG36h11 ...). It has no 4x4..7x7 dictionary, so for those (DICT_7X7_100)
    ``aruco_bc_dict`` names a dictionary file (:func:`aruco_dictionary_text`) instead: aruco's
    ``MarkerDetector::setDictionary(map.getDictionary())`` opens an unknown name as a file path
    (``Dictionary::load`` -> ``loadFromFile``, a plain ``std::ifstream``), relative to the PROCESS's
    working directory, not to the map, so the command line writes that path absolute.

``tagslam``  TagSLAM's ``poses.yaml`` layout: one static body ``world`` at the identity holding every tag::

        bodies:
         - world:
             type: simple
             is_static: true
             default_tag_size: 0.0957
             pose: {position, rotation, position_noise, rotation_noise}
             tags:
               - id: 1
                 size: 0.0957
                 pose:
                   position: {x, y, z}          # metres
                   rotation: {x, y, z}          # rotation vector (axis * angle, rad)
                   position_noise: {x, y, z}    # 1-sigma, m, from the covariance diagonal (marker frame)
                   rotation_noise: {x, y, z}    # 1-sigma, rad

    Sigmas are floored at ``1e-6`` so TagSLAM never builds a zero-sigma (constrained) prior by accident.

``fiducials``  fiducial_slam's ``map.txt``: one line per fiducial,
    ``id x y z roll pitch yaw variance num_obs [neighbour ...]`` — angles in degrees with
    ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (tf2's ``getRPY``), ``variance`` a scalar (here the mean of the
    three position variances, m^2), ``num_obs`` the number of observations and the neighbours the ids
    seen together with it (both known only when the map was just built; 1 and none otherwise).

``json``  tellonav's own schema ``tellonav-map-json/1``::

        {"format": "tellonav-map-json/1", "frame": "world", "dictionary": "DICT_7X7_100",
         "origin_id": 1,
         "markers": [{"id": 1, "size_m": 0.0957,
                      "position_m": [x, y, z], "orientation_xyzw": [qx, qy, qz, qw],
                      "rotation_vector_rad": [rx, ry, rz],
                      "corners_m": [[x, y, z] x 4],            # ArUco order, map frame
                      "covariance": [[6 numbers] x 6],         # rotation then translation, marker frame
                      "position_sigma_m": s}]}                 # sqrt of the largest position eigenvalue
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from slam.mapfile import format_float
from slam.types import MapEstimate, MarkerEstimate
from tellonav.errors import ConfigError
from tellonav.geometry import Transform, rpy_to_matrix, so3_exp
from tellonav.markers import aruco_dictionary, check_dictionary, dictionary_size, marker_corners

FORMATS = ("aruco", "tagslam", "fiducials", "json")
JSON_FORMAT = "tellonav-map-json/1"
_NOISE_FLOOR = 1e-6

# OpenCV dictionary names -> the ArUco library's (Salinas/Munoz) names, where the library has that dictionary.
_ARUCO_LIB_NAMES = {
    "DICT_ARUCO_MIP_36h12": "ARUCO_MIP_36h12",
    "DICT_ARUCO_ORIGINAL": "ARUCO",
    "DICT_APRILTAG_16h5": "TAG16h5",
    "DICT_APRILTAG_25h9": "TAG25h9",
    "DICT_APRILTAG_36h10": "TAG36h10",
    "DICT_APRILTAG_36h11": "TAG36h11",
}


@dataclass(frozen=True, eq=False)
class ExportedMarker:
    """A marker read back from an export: its pose in the map frame, size (m) and 1-sigmas if stored."""

    marker_id: int
    world_T_marker: Transform
    size_m: float
    position_sigma_m: tuple[float, float, float] | None = None
    rotation_sigma_rad: tuple[float, float, float] | None = None


def world_corners(m: MarkerEstimate) -> np.ndarray:
    """The marker's four corners (4, 3) in the world frame, metres, ArUco order TL, TR, BR, BL."""
    return m.world_T_marker.apply(marker_corners(m.size_m))


def marker_pose_from_corners(corners_m: np.ndarray) -> tuple[Transform, float]:
    """``world_T_marker`` and side length (m) of a square from its corners (4, 3), ArUco order.

    The centre is the corners' mean; x runs left to right, y bottom to top; the rotation is the nearest
    proper rotation to those axes (SVD), so slightly non-square input is accepted.
    """
    c = np.asarray(corners_m, dtype=np.float64).reshape(4, 3)
    tl, tr, br, bl = c
    x = (tr - tl) + (br - bl)
    y = (tl - bl) + (tr - br)
    z = np.cross(x, y)
    if np.linalg.norm(x) < 1e-12 or np.linalg.norm(y) < 1e-12 or np.linalg.norm(z) < 1e-18:
        raise ConfigError(f"degenerate marker corners {c.tolist()}")
    axes = np.column_stack([x / np.linalg.norm(x), y / np.linalg.norm(y), z / np.linalg.norm(z)])
    u, _, vt = np.linalg.svd(axes)
    world_R_marker = u @ np.diag([1.0, 1.0, float(np.sign(np.linalg.det(u @ vt)))]) @ vt
    side = float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
    return Transform(world_R_marker, c.mean(axis=0)), side


def _sigmas(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.sqrt(np.clip(np.diag(np.asarray(cov, dtype=np.float64)), 0.0, None))
    return d[:3], d[3:]


# --- aruco MarkerMap -------------------------------------------------------------------------------


def aruco_builtin_name(dictionary: str) -> str | None:
    """The ArUco library's name of OpenCV's ``dictionary``, or None when the library lacks it."""
    check_dictionary(dictionary)
    return _ARUCO_LIB_NAMES.get(dictionary)


_CELL_PX = 8  # pixels per cell of the marker images the bits are read off (their centre pixel)


def aruco_dictionary_text(dictionary: str) -> str:
    """OpenCV's ``dictionary`` as an ArUco library dictionary file (``Dictionary::loadFromFile``).

    A line ``name NAME``, a line ``nbits N`` (cells inside the black border: 49 for 7x7), then one line
    per marker, in id order (the file's line order is aruco's id): its inner cells row by row from the
    top left, white = 1, read off ``cv2.aruco.generateImageMarker``. aruco takes the first character as
    its highest bit and reads a detected marker's cells into bits the same way (``touulong``: bit 0 is
    the bottom-right cell), so the codes match in every rotation it tries.
    """
    import cv2

    d = aruco_dictionary(dictionary)
    n = int(d.markerSize)
    if n * n > 64:  # aruco keeps a code in 64 bits
        raise ConfigError(f"{dictionary}: {n * n} bits per marker, the ArUco library takes at most 64")
    centres = np.arange(1, n + 1) * _CELL_PX + _CELL_PX // 2  # the inner cells, past the one-cell border
    lines = [f"name {dictionary}", f"nbits {n * n}"]
    for marker_id in range(dictionary_size(dictionary)):
        img = cv2.aruco.generateImageMarker(d, marker_id, (n + 2) * _CELL_PX, borderBits=1)
        lines.append("".join("1" if v > 127 else "0" for v in img[np.ix_(centres, centres)].ravel()))
    return "\n".join(lines) + "\n"


def _yaml_string(text: str) -> str:
    """``text`` as a double-quoted YAML scalar that cv::FileStorage reads back as it was (a path)."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def export_aruco(map_estimate: MapEstimate, dictionary_file: str | None = None) -> str:
    """The MarkerMap; ``dictionary_file``: the path ``aruco_bc_dict`` names when the ArUco library lacks
    the map's dictionary (written there from :func:`aruco_dictionary_text`; ignored otherwise)."""
    markers = sorted(map_estimate.markers, key=lambda m: m.marker_id)
    name = aruco_builtin_name(map_estimate.dictionary)
    if name is None:
        if not dictionary_file:
            raise ConfigError(
                f"the ArUco library has no {map_estimate.dictionary}: the map must name a dictionary file"
            )
        name = dictionary_file
    lines = [
        "%YAML:1.0",
        "---",
        f"aruco_bc_dict: {_yaml_string(name)}",
        f"aruco_bc_nmarkers: {len(markers)}",
        "aruco_bc_mInfoType: 1",
        "aruco_bc_markers:",
    ]
    for m in markers:
        corners = ", ".join("[ " + ", ".join(format_float(v) for v in p) + " ]" for p in world_corners(m))
        lines.append(f"   - {{ id: {int(m.marker_id)}, corners: [ {corners} ] }}")
    return "\n".join(lines) + "\n"


def read_aruco(text: str) -> tuple[str, list[ExportedMarker]]:
    """Read an ArUco MarkerMap (metres) with OpenCV's FileStorage, as MarkerMapper does."""
    import cv2

    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except cv2.error as e:
        raise ConfigError(f"not a readable ArUco marker map: {e.err}") from e
    try:
        if fs.getNode("aruco_bc_nmarkers").empty():
            raise ConfigError("not an ArUco marker map: aruco_bc_nmarkers is missing")
        if int(fs.getNode("aruco_bc_mInfoType").real()) != 1:
            raise ConfigError("ArUco marker map is not in metres (aruco_bc_mInfoType != 1)")
        n = int(fs.getNode("aruco_bc_nmarkers").real())
        node = fs.getNode("aruco_bc_markers")
        if node.size() != n:
            raise ConfigError(f"aruco_bc_nmarkers is {n} but aruco_bc_markers has {node.size()} entries")
        out = []
        for i in range(node.size()):
            entry = node.at(i)
            cn = entry.getNode("corners")
            corners = np.array([[cn.at(j).at(k).real() for k in range(3)] for j in range(cn.size())])
            if corners.shape != (4, 3):
                raise ConfigError(f"aruco_bc_markers[{i}]: expected 4 corners of 3 numbers")
            pose, side = marker_pose_from_corners(corners)
            out.append(ExportedMarker(int(entry.getNode("id").real()), pose, side))
        return fs.getNode("aruco_bc_dict").string(), out
    finally:
        fs.release()


# --- TagSLAM poses.yaml ----------------------------------------------------------------------------


def _xyz_block(indent: str, name: str, v: np.ndarray) -> list[str]:
    return [f"{indent}{name}:"] + [f"{indent}  {axis}: {format_float(x)}" for axis, x in zip("xyz", v, strict=True)]


def _tagslam_pose(indent: str, pose: Transform, rot_sigma: np.ndarray, pos_sigma: np.ndarray) -> list[str]:
    return (
        _xyz_block(indent, "position", pose.t)
        + _xyz_block(indent, "rotation", pose.rvec())
        + _xyz_block(indent, "position_noise", np.maximum(pos_sigma, _NOISE_FLOOR))
        + _xyz_block(indent, "rotation_noise", np.maximum(rot_sigma, _NOISE_FLOOR))
    )


def export_tagslam(map_estimate: MapEstimate, body_name: str = "world") -> str:
    markers = sorted(map_estimate.markers, key=lambda m: m.marker_id)
    try:
        default_size = map_estimate.marker(map_estimate.origin_id).size_m
    except KeyError:
        default_size = markers[0].size_m if markers else 0.0
    lines = [
        "bodies:",
        f" - {body_name}:",
        "     type: simple",
        "     is_static: true",
        f"     default_tag_size: {format_float(default_size)}",
        "     pose:",
    ]
    floor = np.full(3, _NOISE_FLOOR)
    lines += _tagslam_pose("       ", Transform.identity(), floor, floor)
    lines.append("     tags:")
    for m in markers:
        rot_s, pos_s = _sigmas(m.covariance)
        lines += [f"       - id: {int(m.marker_id)}", f"         size: {format_float(m.size_m)}", "         pose:"]
        lines += _tagslam_pose("           ", m.world_T_marker, rot_s, pos_s)
    return "\n".join(lines) + "\n"


def read_tagslam(text: str) -> list[ExportedMarker]:
    """The tags of every static body of a TagSLAM poses.yaml, composed with their body's pose."""
    import yaml

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"not valid TagSLAM YAML: {e}") from e

    def vec(d: Mapping, key: str) -> np.ndarray:
        v = d[key]
        return np.array([float(v["x"]), float(v["y"]), float(v["z"])])

    def pose(d: Mapping) -> Transform:
        return Transform(so3_exp(vec(d, "rotation")), vec(d, "position"))

    out = []
    try:
        for entry in doc["bodies"]:
            for body in entry.values():
                world_T_body = pose(body["pose"]) if "pose" in body else Transform.identity()
                for tag in body.get("tags", []) or []:
                    p = tag["pose"]
                    out.append(
                        ExportedMarker(
                            int(tag["id"]),
                            world_T_body * pose(p),
                            float(tag.get("size", body.get("default_tag_size", 0.0))),
                            tuple(vec(p, "position_noise")) if "position_noise" in p else None,
                            tuple(vec(p, "rotation_noise")) if "rotation_noise" in p else None,
                        )
                    )
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ConfigError(f"not a TagSLAM poses.yaml layout: {e!r}") from e
    return out


# --- fiducial_slam map.txt -------------------------------------------------------------------------


def export_fiducials(
    map_estimate: MapEstimate,
    observations: Mapping[int, int] | None = None,
    neighbours: Mapping[int, set[int] | frozenset[int] | tuple[int, ...]] | None = None,
) -> str:
    """fiducial_slam's map.txt. ``observations``/``neighbours`` come from a build (per marker id)."""
    lines = []
    for m in sorted(map_estimate.markers, key=lambda m: m.marker_id):
        x, y, z = (format_float(v) for v in m.world_T_marker.t)
        roll, pitch, yaw = (format_float(math.degrees(a)) for a in m.world_T_marker.rpy())
        variance = format_float(float(np.trace(np.asarray(m.covariance)[3:, 3:])) / 3.0)
        n_obs = int((observations or {}).get(m.marker_id, 1))
        links = sorted(int(i) for i in (neighbours or {}).get(m.marker_id, ()) if i != m.marker_id)
        fields = [str(int(m.marker_id)), x, y, z, roll, pitch, yaw, variance, str(n_obs), *map(str, links)]
        lines.append(" ".join(fields))
    return "\n".join(lines) + ("\n" if lines else "")


@dataclass(frozen=True, eq=False)
class FiducialEntry:
    marker_id: int
    world_T_marker: Transform
    variance: float
    num_obs: int
    neighbours: tuple[int, ...]


def read_fiducials(text: str, source: str = "map.txt") -> list[FiducialEntry]:
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            if len(parts) < 9:
                raise ValueError(f"expected at least 9 fields, got {len(parts)}")
            fid = int(parts[0])
            x, y, z, r, p, yw, var = (float(v) for v in parts[1:8])
            world_R_marker = rpy_to_matrix(math.radians(r), math.radians(p), math.radians(yw))
            links = tuple(int(v) for v in parts[9:])
            out.append(FiducialEntry(fid, Transform(world_R_marker, np.array([x, y, z])), var, int(parts[8]), links))
        except ValueError as e:
            raise ConfigError(f"{source}:{lineno}: {e}") from e
    return out


# --- JSON ------------------------------------------------------------------------------------------


def export_json(map_estimate: MapEstimate) -> str:
    markers = []
    for m in sorted(map_estimate.markers, key=lambda m: m.marker_id):
        markers.append(
            {
                "id": int(m.marker_id),
                "size_m": float(m.size_m),
                "position_m": [float(v) for v in m.world_T_marker.t],
                "orientation_xyzw": [float(v) for v in m.world_T_marker.quat_xyzw()],
                "rotation_vector_rad": [float(v) for v in m.world_T_marker.rvec()],
                "corners_m": [[float(v) for v in p] for p in world_corners(m)],
                "covariance": [[float(v) for v in row] for row in np.asarray(m.covariance, dtype=np.float64)],
                "position_sigma_m": m.position_sigma_m,
            }
        )
    doc = {
        "format": JSON_FORMAT,
        "frame": "world",
        "dictionary": map_estimate.dictionary,
        "origin_id": int(map_estimate.origin_id),
        "markers": markers,
    }
    return json.dumps(doc, indent=2) + "\n"


def map_from_json(text: str, source: str = "map.json") -> MapEstimate:
    try:
        doc = json.loads(text)
        if doc.get("format") != JSON_FORMAT:
            raise ValueError(f"format is {doc.get('format')!r}, expected {JSON_FORMAT!r}")
        markers = []
        for e in doc["markers"]:
            world_T_marker = Transform.from_quat_xyzw(e["orientation_xyzw"], e["position_m"])
            cov = np.array(e["covariance"], dtype=np.float64).reshape(6, 6)
            markers.append(MarkerEstimate(int(e["id"]), float(e["size_m"]), world_T_marker, cov))
        ids = {m.marker_id for m in markers}
        return MapEstimate(
            int(doc["origin_id"]), check_dictionary(str(doc["dictionary"])), tuple(markers),
            anchored_at_origin=int(doc["origin_id"]) in ids,
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"{source}: not a {JSON_FORMAT} file: {e}") from e


def export_map(
    map_estimate: MapEstimate,
    fmt: str,
    observations: Mapping[int, int] | None = None,
    neighbours: Mapping[int, set[int]] | None = None,
    aruco_dictionary_file: str | None = None,
) -> str:
    """The map in format ``fmt`` (one of :data:`FORMATS`); ``aruco_dictionary_file`` see :func:`export_aruco`."""
    if fmt == "aruco":
        return export_aruco(map_estimate, aruco_dictionary_file)
    if fmt == "tagslam":
        return export_tagslam(map_estimate)
    if fmt == "fiducials":
        return export_fiducials(map_estimate, observations, neighbours)
    if fmt == "json":
        return export_json(map_estimate)
    raise ConfigError(f"unknown export format {fmt!r}; one of {', '.join(FORMATS)}")
