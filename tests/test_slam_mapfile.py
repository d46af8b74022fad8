"""The map file: exact round trip and every validation error (file:line: field: message)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import map_text

from slam.mapfile import format_float, load_map, map_from_text, map_to_text, save_map
from slam.types import MapEstimate, MarkerEstimate
from tellonav.errors import ConfigError
from tellonav.geometry import Transform


def random_map(seed: int = 7, n: int = 5) -> MapEstimate:
    rng = np.random.default_rng(seed)
    markers = []
    for i in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        A = rng.normal(size=(6, 6)) * 10.0 ** rng.uniform(-6, -2)
        cov = A @ A.T
        T = Transform.from_quat_xyzw(q, rng.uniform(-5, 5, size=3))
        markers.append(MarkerEstimate(i * 3 + 1, float(rng.uniform(0.05, 0.3)), T, cov))
    markers[0] = MarkerEstimate(1, 0.0957, Transform.identity(), np.zeros((6, 6)))
    return MapEstimate(origin_id=1, dictionary="DICT_7X7_100", markers=tuple(markers))


def test_round_trip_is_exact(tmp_path) -> None:
    m = random_map()
    path = tmp_path / "map.yaml"
    save_map(m, path)
    back = load_map(path)
    assert back.origin_id == 1 and back.dictionary == "DICT_7X7_100" and back.anchored_at_origin
    assert back.ids == tuple(sorted(m.ids))
    for a in m.markers:
        b = back.marker(a.marker_id)
        assert b.size_m == a.size_m
        assert np.array_equal(b.world_T_marker.t, a.world_T_marker.t)
        # the quaternion text is exact; the rotation matrix rebuilt from it agrees to a few ulps
        assert np.allclose(b.world_T_marker.R, a.world_T_marker.R, rtol=0, atol=1e-15)
        assert np.array_equal(b.covariance, 0.5 * (a.covariance + a.covariance.T))
    # writing the loaded map again gives the same text, quaternions aside (matrix <-> quaternion rounding)
    def strip(t: str) -> list[str]:
        return [ln for ln in t.splitlines() if "orientation_xyzw" not in ln]

    assert strip(map_to_text(back)) == strip(path.read_text())


def test_layout_is_the_documented_one() -> None:
    text = map_to_text(random_map(n=2))
    lines = text.splitlines()
    head = ["format: tellonav-map/1", "frame: world", "dictionary: DICT_7X7_100", "origin_id: 1", "markers:"]
    assert lines[:5] == head
    assert lines[5:10] == [
        "  - id: 1",
        "    size_m: 0.0957",
        "    position_m: [0.0, 0.0, 0.0]",
        "    orientation_xyzw: [0.0, 0.0, 0.0, 1.0]",
        "    covariance: [" + ", ".join(["0.0"] * 36) + "]",
    ]


def test_small_numbers_stay_numbers() -> None:
    assert format_float(1e-05) == "1.0e-05"
    assert format_float(1.5e300) == "1.5e+300"
    m = MapEstimate(1, "DICT_4X4_50", (MarkerEstimate(1, 0.1, Transform.identity(), np.eye(6) * 1e-7),))
    back = map_from_text(map_to_text(m), "mem")
    assert back.marker(1).covariance[0, 0] == 1e-7


GOOD = map_text(0.0, 1.0)


def test_good_text_loads() -> None:
    m = map_from_text(GOOD, "good.yaml")
    assert m.ids == (1, 2) and m.marker(2).world_T_marker.t[0] == 1.0


P2 = "position_m: [1.0, 0.0, 0.0]"  # the second marker's position line


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("format: tellonav-map/1", "format: tellonav-map/2", "m.yaml:1: format: expected 'tellonav-map/1'"),
        ("frame: world", "frame: map", "m.yaml:2: frame: expected 'world', got 'map'"),
        ("dictionary: DICT_7X7_100", "dictionary: DICT_9X9_1", "m.yaml:3: dictionary: unknown dictionary 'DICT_9X9_1'"),
        ("origin_id: 1", "origin_id: one", "m.yaml:4: origin_id: expected a whole number"),
        ("origin_id: 1", "origin_id: -1", "m.yaml:4: origin_id: must be >= 0"),
        ("  - id: 2", "  - id: 1", "m.yaml:11: markers[1].id: duplicate marker id 1 (first at markers[0])"),
        ("  - id: 2", "  - id: -2", "m.yaml:11: markers[1].id: must be >= 0"),
        ("    size_m: 0.0957\n    position_m: [1.0", "    size_m: -0.1\n    position_m: [1.0",
         "m.yaml:12: markers[1].size_m: must be > 0, got -0.1"),
        (P2, "position_m: [1.0, 0.0]", "m.yaml:13: markers[1].position_m: expected 3 numbers, got 2"),
        (P2, "position_m: [1.0, x, 0.0]", "m.yaml:13: markers[1].position_m: expected a number"),
        (P2, "position_m: [1.0, .nan, 0.0]", "m.yaml:13: markers[1].position_m: expected a finite"),
    ],
)
def test_validation_errors_name_file_line_field(old: str, new: str, expected: str) -> None:
    assert old in GOOD
    with pytest.raises(ConfigError) as e:
        map_from_text(GOOD.replace(old, new, 1) if old != "  - id: 2" else GOOD.replace(old, new), "m.yaml")
    assert str(e.value).startswith(expected), str(e.value)


def _second_marker_field(field: str, value: str) -> str:
    lines = GOOD.splitlines()
    idx = [i for i, ln in enumerate(lines) if ln.strip().startswith(field + ":")][1]
    lines[idx] = f"    {field}: {value}"
    return "\n".join(lines) + "\n"


def test_quaternion_must_be_unit() -> None:
    with pytest.raises(ConfigError, match=r"^m\.yaml:14: markers\[1\]\.orientation_xyzw: must be a unit quaternion"):
        map_from_text(_second_marker_field("orientation_xyzw", "[0.0, 0.0, 0.0, 2.0]"), "m.yaml")
    with pytest.raises(ConfigError, match=r"^m\.yaml:14: markers\[1\]\.orientation_xyzw: expected 4 numbers"):
        map_from_text(_second_marker_field("orientation_xyzw", "[0.0, 0.0, 1.0]"), "m.yaml")


def test_covariance_must_be_36_symmetric_psd() -> None:
    with pytest.raises(ConfigError, match=r"^m\.yaml:15: markers\[1\]\.covariance: expected 36 numbers, got 35"):
        map_from_text(_second_marker_field("covariance", "[" + ", ".join(["0.0"] * 35) + "]"), "m.yaml")
    asym = np.zeros((6, 6))
    asym[0, 1] = 1e-3
    with pytest.raises(ConfigError, match=r"^m\.yaml:15: markers\[1\]\.covariance: must be symmetric"):
        map_from_text(_second_marker_field("covariance", str(asym.reshape(-1).tolist())), "m.yaml")
    neg = -np.eye(6) * 1e-4
    with pytest.raises(ConfigError, match=r"^m\.yaml:15: markers\[1\]\.covariance: must be positive semi-definite"):
        map_from_text(_second_marker_field("covariance", str(neg.reshape(-1).tolist())), "m.yaml")


def test_missing_fields_and_sections() -> None:
    with pytest.raises(ConfigError, match=r"^m\.yaml:11: markers\[1\]\.size_m: required field is missing"):
        lines = [ln for ln in GOOD.splitlines()]
        del lines[11]
        map_from_text("\n".join(lines), "m.yaml")
    with pytest.raises(ConfigError, match=r"^m\.yaml:1: markers: required list is missing"):
        map_from_text(GOOD.split("markers:")[0], "m.yaml")
    with pytest.raises(ConfigError, match=r"^m\.yaml:5: markers: the map has no markers"):
        map_from_text(GOOD.split("markers:")[0] + "markers: []\n", "m.yaml")
    with pytest.raises(ConfigError, match=r"^m\.yaml:1: \(top level\): the file is empty"):
        map_from_text("", "m.yaml")
    with pytest.raises(ConfigError, match=r"^m\.yaml:\d+: not valid YAML"):
        map_from_text("format: [unclosed\n", "m.yaml")


def test_origin_not_in_map_means_not_anchored() -> None:
    m = map_from_text(GOOD.replace("origin_id: 1", "origin_id: 9"), "m.yaml")
    assert m.origin_id == 9 and not m.anchored_at_origin


def test_missing_file_is_a_config_error(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.yaml: cannot read the map file"):
        load_map(tmp_path / "nope.yaml")
