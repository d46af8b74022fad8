import math

import numpy as np
import pytest

from tellonav.geometry import Transform, matrix_to_quat_xyzw, quat_xyzw_to_matrix, rot_x, rpy_to_matrix


def random_transform(rng: np.random.Generator) -> Transform:
    q = rng.normal(size=4)
    return Transform.from_quat_xyzw(q / np.linalg.norm(q), rng.normal(size=3))


def test_compose_maps_points_through_inner_frame():
    rng = np.random.default_rng(1)
    a_T_b, b_T_c = random_transform(rng), random_transform(rng)
    p_c = rng.normal(size=(5, 3))
    assert np.allclose((a_T_b * b_T_c).apply(p_c), a_T_b.apply(b_T_c.apply(p_c)))


def test_inverse_round_trip():
    rng = np.random.default_rng(2)
    T = random_transform(rng)
    assert np.allclose((T * T.inverse()).matrix(), np.eye(4), atol=1e-12)


def test_quaternion_round_trip_and_sign():
    rng = np.random.default_rng(3)
    for _ in range(50):
        T = random_transform(rng)
        q = matrix_to_quat_xyzw(T.R)
        assert q[3] >= 0
        assert np.allclose(quat_xyzw_to_matrix(q), T.R, atol=1e-10)


def test_rpy_convention_is_z_y_x():
    R = rpy_to_matrix(0.1, -0.2, 0.3)
    T = Transform(R, np.zeros(3))
    assert np.allclose(T.rpy(), (0.1, -0.2, 0.3))
    # yaw of 90 deg turns body x into world y
    assert np.allclose(rpy_to_matrix(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0])


def test_angle_and_distance():
    a = Transform.identity()
    b = Transform(rot_x(0.25), [3.0, 4.0, 0.0])
    assert a.angle_to(b) == pytest.approx(0.25)
    assert a.distance_to(b) == pytest.approx(5.0)


def test_rejects_bad_shapes_and_is_immutable():
    with pytest.raises(ValueError):
        Transform(np.eye(2), np.zeros(3))
    T = Transform.identity()
    with pytest.raises(ValueError):
        T.t[0] = 1.0
