"""Exports to ArUco MarkerMap, TagSLAM poses.yaml, fiducial_slam map.txt and JSON: exact numbers, round trips."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from slam.export import (
    aruco_builtin_name,
    aruco_dictionary_text,
    export_aruco,
    export_fiducials,
    export_json,
    export_map,
    export_tagslam,
    map_from_json,
    marker_pose_from_corners,
    read_aruco,
    read_fiducials,
    read_tagslam,
)
from slam.types import MapEstimate, MarkerEstimate
from tellonav.errors import ConfigError
from tellonav.geometry import Transform, rot_x, rot_z
from tellonav.markers import aruco_dictionary


def sample_map(seed: int = 3) -> MapEstimate:
    rng = np.random.default_rng(seed)
    markers = [MarkerEstimate(1, 0.0957, Transform.identity(), np.zeros((6, 6)))]
    for mid in (4, 7, 12):
        q = rng.normal(size=4)
        cov = np.diag(rng.uniform(1e-6, 1e-3, size=6))
        markers.append(
            MarkerEstimate(mid, float(rng.uniform(0.08, 0.2)), Transform.from_quat_xyzw(q, rng.uniform(-3, 3, 3)), cov)
        )
    return MapEstimate(origin_id=1, dictionary="DICT_7X7_100", markers=tuple(markers))


def test_aruco_layout_and_exact_corners() -> None:
    # a floor marker 1 m ahead, turned 90 degrees about z: TL corner (-h, h, 0) maps to (1 - h, -h, 0)
    h = 0.05
    m = MapEstimate(2, "DICT_ARUCO_MIP_36h12", (MarkerEstimate(2, 0.1, Transform(rot_z(math.pi / 2), [1, 0, 0]),
                                                              np.zeros((6, 6))),))
    text = export_aruco(m)
    lines = text.splitlines()
    assert lines[:6] == [
        "%YAML:1.0",
        "---",
        'aruco_bc_dict: "ARUCO_MIP_36h12"',
        "aruco_bc_nmarkers: 1",
        "aruco_bc_mInfoType: 1",
        "aruco_bc_markers:",
    ]
    _, back = read_aruco(text)
    corners = Transform(rot_z(math.pi / 2), [1, 0, 0]).apply(np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]]))
    assert np.allclose(corners[0], [1 - h, -h, 0], atol=1e-15)
    assert back[0].marker_id == 2
    assert np.allclose(back[0].world_T_marker.t, [1, 0, 0], atol=1e-15)
    assert back[0].size_m == pytest.approx(0.1, abs=1e-15)


def test_aruco_round_trip_corners_back_to_poses() -> None:
    m = sample_map()
    # the ArUco library has no 7x7 dictionary: the map names the file written for it, as it was given
    path = '/maps/a "b"/DICT_7X7_100.dict'
    dictionary, back = read_aruco(export_aruco(m, path))
    assert dictionary == path
    with pytest.raises(ConfigError, match="the ArUco library has no DICT_7X7_100: the map must name a dictionary"):
        export_aruco(m)
    assert [b.marker_id for b in back] == [1, 4, 7, 12]
    for b in back:
        a = m.marker(b.marker_id)
        assert b.world_T_marker.distance_to(a.world_T_marker) < 1e-12
        assert np.allclose(b.world_T_marker.R, a.world_T_marker.R, rtol=0, atol=1e-12)
        assert b.size_m == pytest.approx(a.size_m, rel=1e-12)


def _marker_from_bits(bits: str, n: int, cell_px: int = 20) -> np.ndarray:
    """A printable marker image from a dictionary file's line: the cells, the black border, a white
    quiet zone of one cell, each cell ``cell_px`` pixels."""
    cells = np.zeros((n + 2, n + 2), np.uint8)
    cells[1:-1, 1:-1] = np.array([255 if b == "1" else 0 for b in bits], np.uint8).reshape(n, n)
    img = np.kron(cells, np.ones((cell_px, cell_px), np.uint8))
    return np.pad(img, cell_px, constant_values=255)


def test_aruco_dictionary_file_holds_opencvs_markers() -> None:
    import cv2

    text = aruco_dictionary_text("DICT_7X7_100")
    lines = text.splitlines()
    assert lines[:2] == ["name DICT_7X7_100", "nbits 49"] and text.endswith("\n")
    codes = lines[2:]
    assert len(codes) == 100 and all(len(c) == 49 and set(c) <= {"0", "1"} for c in codes)
    assert len(set(codes)) == 100
    # a line is marker <line index>: rebuilt from its bits, OpenCV's own detector reads that id, also
    # turned (aruco tries the four rotations of one code, as OpenCV does)
    detector = cv2.aruco.ArucoDetector(aruco_dictionary("DICT_7X7_100"), cv2.aruco.DetectorParameters())
    for marker_id in (0, 1, 42, 99):
        img = _marker_from_bits(codes[marker_id], 7)
        for turns in (0, 1):
            _, ids, _ = detector.detectMarkers(np.rot90(img, turns).copy())
            assert ids is not None and ids.ravel().tolist() == [marker_id], (marker_id, turns)
    # another size: DICT_4X4_50 has 16 cells a marker
    four = aruco_dictionary_text("DICT_4X4_50").splitlines()
    assert four[1] == "nbits 16" and len(four) == 52
    four_detector = cv2.aruco.ArucoDetector(aruco_dictionary("DICT_4X4_50"))
    _, ids, _ = four_detector.detectMarkers(_marker_from_bits(four[2 + 7], 4))
    assert ids is not None and ids.ravel().tolist() == [7]


def test_aruco_builtin_dictionaries_need_no_file() -> None:
    assert aruco_builtin_name("DICT_APRILTAG_36h11") == "TAG36h11"
    assert aruco_builtin_name("DICT_ARUCO_MIP_36h12") == "ARUCO_MIP_36h12"
    assert aruco_builtin_name("DICT_7X7_100") is None and aruco_builtin_name("DICT_4X4_50") is None
    m = MapEstimate(1, "DICT_APRILTAG_36h11", (MarkerEstimate(1, 0.16, Transform.identity(), np.zeros((6, 6))),))
    assert read_aruco(export_aruco(m, "ignored.dict"))[0] == "TAG36h11"


def test_pose_from_corners_rejects_degenerate() -> None:
    with pytest.raises(ConfigError, match="degenerate"):
        marker_pose_from_corners(np.zeros((4, 3)))


def test_read_aruco_rejects_pixel_maps_and_junk() -> None:
    text = export_aruco(sample_map(), "d.dict").replace("aruco_bc_mInfoType: 1", "aruco_bc_mInfoType: 0")
    with pytest.raises(ConfigError, match="not in metres"):
        read_aruco(text)
    with pytest.raises(ConfigError):
        read_aruco("%YAML:1.0\n---\nfoo: 1\n")


def test_tagslam_layout_and_round_trip() -> None:
    m = sample_map()
    text = export_tagslam(m)
    import yaml

    doc = yaml.safe_load(text)
    body = doc["bodies"][0]["world"]
    assert body["is_static"] is True and body["type"] == "simple" and body["default_tag_size"] == 0.0957
    tag4 = next(t for t in body["tags"] if t["id"] == 4)
    a = m.marker(4)
    assert set(tag4["pose"]) == {"position", "rotation", "position_noise", "rotation_noise"}
    assert [tag4["pose"]["position"][k] for k in "xyz"] == a.world_T_marker.t.tolist()
    assert [tag4["pose"]["rotation"][k] for k in "xyz"] == a.world_T_marker.rvec().tolist()
    assert [tag4["pose"]["position_noise"][k] for k in "xyz"] == np.sqrt(np.diag(a.covariance)[3:]).tolist()
    assert [tag4["pose"]["rotation_noise"][k] for k in "xyz"] == np.sqrt(np.diag(a.covariance)[:3]).tolist()
    # the exactly known origin gets the noise floor, never a zero sigma
    tag1 = next(t for t in body["tags"] if t["id"] == 1)
    assert tag1["pose"]["position_noise"]["x"] == 1e-6
    for b in read_tagslam(text):
        a = m.marker(b.marker_id)
        assert b.world_T_marker.distance_to(a.world_T_marker) < 1e-15
        assert np.allclose(b.world_T_marker.R, a.world_T_marker.R, rtol=0, atol=1e-12)
        assert b.size_m == a.size_m


def test_tagslam_reader_composes_body_pose() -> None:
    text = """bodies:
 - lab:
     type: simple
     is_static: true
     default_tag_size: 0.2
     pose:
       position: {x: 1.0, y: 0.0, z: 0.0}
       rotation: {x: 0.0, y: 0.0, z: 1.5707963267948966}
     tags:
       - id: 3
         pose:
           position: {x: 1.0, y: 0.0, z: 0.0}
           rotation: {x: 0.0, y: 0.0, z: 0.0}
"""
    (tag,) = read_tagslam(text)
    assert tag.size_m == 0.2 and tag.position_sigma_m is None
    assert np.allclose(tag.world_T_marker.t, [1.0, 1.0, 0.0], atol=1e-12)


def test_fiducials_line_format_exact_numbers() -> None:
    T = Transform.from_rpy(math.radians(10), math.radians(-20), math.radians(30), [1.5, -2.0, 0.25])
    cov = np.diag([1e-4, 1e-4, 1e-4, 1e-4, 2e-4, 3e-4])
    m = MapEstimate(5, "DICT_5X5_1000", (MarkerEstimate(5, 0.14, T, cov), MarkerEstimate(6, 0.14, T, cov)))
    text = export_fiducials(m, observations={5: 42}, neighbours={5: {6, 5}, 6: {5}})
    first = text.splitlines()[0].split()
    assert first[0] == "5"
    assert [float(v) for v in first[1:4]] == [1.5, -2.0, 0.25]
    assert [float(v) for v in first[4:7]] == pytest.approx([10.0, -20.0, 30.0], abs=1e-12)
    assert float(first[7]) == pytest.approx(2e-4, rel=1e-12)  # mean of the position variances
    assert first[8:] == ["42", "6"]  # observations, then neighbours (never itself)
    assert text.splitlines()[1].split()[8:] == ["1", "5"]
    entries = read_fiducials(text)
    assert entries[0].world_T_marker.distance_to(T) < 1e-15 and entries[0].world_T_marker.angle_to(T) < 1e-12
    assert entries[0].num_obs == 42 and entries[0].neighbours == (6,)


def test_fiducials_reader_names_line() -> None:
    with pytest.raises(ConfigError, match=r"^map\.txt:2: expected at least 9 fields"):
        read_fiducials("1 0 0 0 0 0 0 0 1\n2 0 0\n")


def test_fiducials_angles_follow_tf2_rpy_for_a_ceiling_marker() -> None:
    # fiducial_slam's init_map writes a ceiling marker as "id 0 0 0 180 0 180": Rz(180) Rx(180)
    T = Transform(rot_z(math.pi) @ rot_x(math.pi), [0, 0, 0])
    m = MapEstimate(0, "DICT_5X5_1000", (MarkerEstimate(0, 0.14, T, np.zeros((6, 6))),))
    (entry,) = read_fiducials(export_fiducials(m))
    assert entry.world_T_marker.angle_to(T) < 1e-12


def test_json_schema_and_exact_round_trip() -> None:
    m = sample_map()
    text = export_json(m)
    doc = json.loads(text)
    assert doc["format"] == "tellonav-map-json/1" and doc["frame"] == "world" and doc["origin_id"] == 1
    e = next(x for x in doc["markers"] if x["id"] == 7)
    a = m.marker(7)
    assert e["position_m"] == a.world_T_marker.t.tolist()
    assert np.array(e["corners_m"]).shape == (4, 3)
    assert e["position_sigma_m"] == a.position_sigma_m
    back = map_from_json(text)
    for b in back.markers:
        a = m.marker(b.marker_id)
        assert np.array_equal(b.world_T_marker.t, a.world_T_marker.t)
        assert np.allclose(b.world_T_marker.R, a.world_T_marker.R, rtol=0, atol=1e-15)
        assert np.array_equal(b.covariance, a.covariance)
        assert b.size_m == a.size_m
    with pytest.raises(ConfigError, match="not a tellonav-map-json/1 file"):
        map_from_json('{"format": "other"}')


def test_export_map_dispatch() -> None:
    m = sample_map()
    assert export_map(m, "json") == export_json(m)
    assert export_map(m, "aruco", aruco_dictionary_file="d.dict").startswith("%YAML:1.0\n")
    with pytest.raises(ConfigError, match="unknown export format 'csv'"):
        export_map(m, "csv")
