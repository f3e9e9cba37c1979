"""quatanim.quat against the lecture's identities, usd-core's Gf and scipy."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from quatanim import quat
from quatanim.errors import InvalidDataError

from helpers import random_quats, rotation_angle_between, wxyz_to_xyzw, xyzw_to_wxyz

ONE, I, J, K = np.eye(4)  # noqa: E741 - the quaternion units are named i, j, k


@pytest.mark.parametrize(
    "a, b, expected",
    [
        (I, I, -ONE), (J, J, -ONE), (K, K, -ONE),
        (I, J, K), (J, I, -K), (J, K, I), (K, J, -I), (K, I, J), (I, K, -J),
        (ONE, I, I), (J, ONE, J),
    ],
)
def test_multiplication_table(a, b, expected):
    np.testing.assert_array_equal(quat.multiply(a, b), expected)


def test_ijk_is_minus_one():
    np.testing.assert_array_equal(quat.multiply(quat.multiply(I, J), K), -ONE)


def test_product_formula_scalar_vector_form(rng):
    p, q = rng.normal(size=(2, 4))
    s1, v1, s2, v2 = p[0], p[1:], q[0], q[1:]
    expected = np.r_[s1 * s2 - v1 @ v2, s1 * v2 + s2 * v1 + np.cross(v1, v2)]
    np.testing.assert_allclose(quat.multiply(p, q), expected, rtol=1e-14, atol=1e-15)


def test_non_commutative_and_norm_multiplicative(rng):
    p, q = rng.normal(size=(2, 100, 4))
    assert not np.allclose(quat.multiply(p, q), quat.multiply(q, p))
    np.testing.assert_allclose(quat.norm(quat.multiply(p, q)), quat.norm(p) * quat.norm(q), rtol=1e-13)


def test_sum_is_componentwise_and_conjugate_reverses_products(rng):
    p, q = rng.normal(size=(2, 50, 4))
    np.testing.assert_allclose(
        quat.conjugate(quat.multiply(p, q)), quat.multiply(quat.conjugate(q), quat.conjugate(p)), atol=1e-14
    )
    np.testing.assert_allclose(quat.multiply(p, quat.conjugate(p))[:, 0], quat.norm(p) ** 2, rtol=1e-14)


def test_inverse_is_conjugate_over_norm_squared(rng):
    p = rng.normal(size=(50, 4)) * 3
    np.testing.assert_allclose(quat.inverse(p), quat.conjugate(p) / (quat.norm(p) ** 2)[:, None], rtol=1e-14)
    np.testing.assert_allclose(quat.multiply(p, quat.inverse(p)), np.tile(ONE, (50, 1)), atol=1e-14)


def test_unit_quaternions_form_a_group(rng):
    p, q, r = (random_quats(rng, 40) for _ in range(3))
    np.testing.assert_allclose(quat.norm(quat.multiply(p, q)), 1.0, atol=1e-15)  # closure
    np.testing.assert_allclose(  # associativity
        quat.multiply(quat.multiply(p, q), r), quat.multiply(p, quat.multiply(q, r)), atol=1e-15
    )
    np.testing.assert_allclose(quat.multiply(p, quat.inverse(p)), quat.identity((40,)), atol=1e-15)


def test_functions_do_not_mutate_inputs(rng):
    p, q = random_quats(rng, 10), random_quats(rng, 10)
    q[0] = -p[0]
    before = (p.copy(), q.copy())
    for fn in (quat.multiply, lambda a, b: quat.slerp(a, b, 0.3), quat.angle):
        fn(p, q)
    quat.make_continuous(q), quat.normalize(q), quat.log(q), quat.to_matrix(q)
    np.testing.assert_array_equal(p, before[0])
    np.testing.assert_array_equal(q, before[1])


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [1e-300, 0, 0, 0], [np.nan, 1, 0, 0], [np.inf, 0, 0, 0]])
def test_normalize_refuses_zero_underflowing_and_nonfinite(bad):
    with pytest.raises(ValueError, match="finite nonzero norm"):
        quat.normalize(bad)


def test_shape_is_checked():
    with pytest.raises(ValueError, match=r"Expected `q` to have shape \(\.\.\., 4\), got \(3,\)"):
        quat.normalize([1, 0, 0])


def test_broadcasting(rng):
    p = random_quats(rng, 5)[:, None, :]
    q = random_quats(rng, 7)[None, :, :]
    assert quat.multiply(p, q).shape == (5, 7, 4)
    assert quat.slerp(p, q, np.linspace(0, 1, 7)).shape == (5, 7, 4)


def test_rotation_by_twice_the_half_angle():
    # q = (cos a, n sin a) rotates by 2a about n.
    a = 0.4
    q = np.r_[np.cos(a), np.sin(a) * np.array([0, 0, 1.0])]
    v = quat.rotate(q, [1.0, 0, 0])
    np.testing.assert_allclose(v, [np.cos(2 * a), np.sin(2 * a), 0], atol=1e-15)


def test_rotate_equals_sandwich_product_and_rodrigues(rng):
    q = random_quats(rng, 200)
    r = rng.normal(size=(200, 3))
    pure = np.concatenate([np.zeros((200, 1)), r], axis=1)
    sandwich = quat.multiply(quat.multiply(q, pure), quat.conjugate(q))
    np.testing.assert_allclose(sandwich[:, 0], 0, atol=1e-14)
    np.testing.assert_allclose(quat.rotate(q, r), sandwich[:, 1:], atol=1e-13)
    axis, theta = quat.to_axis_angle(q)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    rodrigues = r * c + np.cross(axis, r) * s + axis * np.sum(axis * r, axis=1, keepdims=True) * (1 - c)
    np.testing.assert_allclose(quat.rotate(q, r), rodrigues, atol=1e-13)


def test_non_unit_quaternion_rotates_by_p_r_p_inverse(rng):
    p = rng.normal(size=(50, 4)) * rng.uniform(0.01, 100, size=(50, 1))
    r = rng.normal(size=(50, 3))
    pure = np.concatenate([np.zeros((50, 1)), r], axis=1)
    expected = quat.multiply(quat.multiply(p, pure), quat.inverse(p))[:, 1:]
    np.testing.assert_allclose(quat.rotate(p, r), expected, atol=1e-12)
    np.testing.assert_allclose(quat.rotate(p, r), quat.rotate(quat.normalize(p), r), atol=1e-13)


def test_q_and_minus_q_rotate_alike(rng):
    q = random_quats(rng, 100)
    r = rng.normal(size=(100, 3))
    np.testing.assert_allclose(quat.rotate(q, r), quat.rotate(-q, r), atol=1e-14)
    np.testing.assert_allclose(quat.to_matrix(q), quat.to_matrix(-q), atol=1e-15)


def test_composition_applies_right_factor_first(rng):
    q1, q2 = random_quats(rng, 100), random_quats(rng, 100)
    r = rng.normal(size=(100, 3))
    np.testing.assert_allclose(quat.rotate(q2, quat.rotate(q1, r)), quat.rotate(quat.multiply(q2, q1), r), atol=1e-13)
    m = quat.to_matrix(quat.multiply(q2, q1))
    np.testing.assert_allclose(m, quat.to_matrix(q2) @ quat.to_matrix(q1), atol=1e-14)


def test_matrix_acts_on_column_vectors(rng):
    q = random_quats(rng, 100)
    r = rng.normal(size=(100, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", quat.to_matrix(q), r), quat.rotate(q, r), atol=1e-13)


def test_to_matrix_matches_scipy(rng):
    q = random_quats(rng, 500)
    np.testing.assert_allclose(quat.to_matrix(q), Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix(), atol=1e-14)


def test_from_matrix_matches_scipy_and_round_trips(rng):
    q = random_quats(rng, 500)
    m = Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix()
    back = quat.from_matrix(m)
    assert np.all(back[:, 0] >= 0)
    assert np.max(rotation_angle_between(back, q)) < 1e-14 * 10
    np.testing.assert_allclose(quat.to_matrix(back), m, atol=1e-14)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 1], [0.6, 0, -0.8]])
def test_from_matrix_half_turns(axis):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    m = 2 * np.outer(axis, axis) - np.eye(3)  # rotation by pi about `axis`
    q = quat.from_matrix(m)
    np.testing.assert_allclose(abs(q[0]), 0, atol=1e-15)
    np.testing.assert_allclose(np.abs(q[1:]), np.abs(axis), atol=1e-15)
    np.testing.assert_allclose(quat.to_matrix(q), m, atol=1e-15)


def test_axis_angle_round_trip_and_scipy(rng):
    axis = rng.normal(size=(300, 3))
    angle = rng.uniform(-2 * np.pi, 2 * np.pi, size=300)
    q = quat.from_axis_angle(axis, angle)
    rotvec = axis / np.linalg.norm(axis, axis=1, keepdims=True) * angle[:, None]
    np.testing.assert_allclose(np.abs(np.sum(q * xyzw_to_wxyz(Rotation.from_rotvec(rotvec).as_quat()), axis=1)), 1, atol=1e-14)
    axis2, angle2 = quat.to_axis_angle(q)
    assert np.all((angle2 >= 0) & (angle2 <= np.pi))
    np.testing.assert_allclose(angle2, Rotation.from_rotvec(rotvec).magnitude(), atol=1e-13)
    np.testing.assert_allclose(quat.to_matrix(quat.from_axis_angle(axis2, angle2)), quat.to_matrix(q), atol=1e-13)


def test_identity_axis_angle_is_defined():
    axis, angle = quat.to_axis_angle([1.0, 0, 0, 0])
    np.testing.assert_array_equal(axis, [1, 0, 0])
    assert angle == 0


def test_exp_log_inverse_and_power(rng):
    q = random_quats(rng, 200)
    q = np.where(q[:, :1] < 0, -q, q)
    np.testing.assert_allclose(quat.exp(quat.log(q)), q, atol=1e-14)
    scale = rng.uniform(0.1, 10, size=(200, 1))
    np.testing.assert_allclose(quat.exp(quat.log(q * scale)) / scale, q, atol=1e-14)
    np.testing.assert_allclose(quat.power(q, 2.0), quat.multiply(q, q), atol=1e-14)
    half = quat.power(q, 0.5)
    np.testing.assert_allclose(quat.multiply(half, half), q, atol=1e-14)
    np.testing.assert_allclose(quat.power(q, 0.0), quat.identity((200,)), atol=1e-15)


def test_log_of_unit_quaternion_is_half_rotation_vector(rng):
    q = random_quats(rng, 100)
    q = np.where(q[:, :1] < 0, -q, q)
    np.testing.assert_allclose(2 * quat.log(q)[:, 1:], Rotation.from_quat(wxyz_to_xyzw(q)).as_rotvec(), atol=1e-14)
    np.testing.assert_allclose(quat.log(q)[:, 0], 0, atol=1e-15)


def test_log_edge_cases():
    np.testing.assert_array_equal(quat.log([1.0, 0, 0, 0]), [0, 0, 0, 0])
    np.testing.assert_allclose(quat.log([-1.0, 0, 0, 0]), [0, np.pi, 0, 0])
    np.testing.assert_allclose(quat.exp(quat.log([-2.0, 0, 0, 0])), [-2, 0, 0, 0], atol=1e-15)
    tiny = np.array([1.0, 1e-20, 0, 0])
    np.testing.assert_allclose(quat.log(tiny), [0, 1e-20, 0, 0], rtol=1e-15)


def test_angle_is_sign_indifferent_and_exact_for_tiny_angles(rng):
    p = random_quats(rng, 100)
    q = random_quats(rng, 100)
    expected = Rotation.from_quat(wxyz_to_xyzw(p)).inv() * Rotation.from_quat(wxyz_to_xyzw(q))
    np.testing.assert_allclose(quat.angle(p, q), expected.magnitude(), atol=1e-13)
    np.testing.assert_allclose(quat.angle(p, -q), quat.angle(p, q), atol=1e-15)
    for tiny in (1e-9, 1e-12, 1e-15):
        r = quat.from_axis_angle([0.3, -0.2, 0.9], tiny)
        assert quat.angle(quat.identity(), r) == pytest.approx(tiny, rel=1e-12)
    assert quat.angle([1, 0, 0, 0], [0, 1, 0, 0]) == pytest.approx(np.pi)


def test_slerp_matches_scipy_shortest_path(rng):
    p, q = random_quats(rng, 300), random_quats(rng, 300)
    u = rng.uniform(0, 1, 300)
    ours = quat.slerp(p, q, u)
    for k in range(0, 300, 30):
        from scipy.spatial.transform import Slerp

        ref = Slerp([0, 1], Rotation.from_quat(wxyz_to_xyzw(np.stack([p[k], q[k]]))))([u[k]])
        assert rotation_angle_between(ours[k], xyzw_to_wxyz(ref.as_quat()[0])) < 1e-12
    np.testing.assert_allclose(quat.norm(ours), 1, atol=1e-15)


def test_slerp_moves_evenly_and_lerp_does_not():
    p = quat.identity()
    q = quat.from_axis_angle([0, 0, 1], 2.5)
    u = np.linspace(0, 1, 11)
    path = quat.slerp(p, q, u)
    steps = quat.angle(path[:-1], path[1:])
    np.testing.assert_allclose(steps, 0.25, atol=1e-14)
    lerp = quat.normalize((1 - u)[:, None] * p + u[:, None] * q)
    lerp_steps = quat.angle(lerp[:-1], lerp[1:])
    assert lerp_steps.max() - lerp_steps.min() > 0.05  # normalized LERP speeds up mid-way


def test_slerp_ends_and_equal_keys():
    p = quat.from_axis_angle([1, 2, 3], 0.7)
    q = quat.from_axis_angle([-1, 0, 3], 2.0)
    np.testing.assert_array_equal(quat.slerp(p, q, 0.0), p)
    np.testing.assert_allclose(quat.slerp(p, q, 1.0), q, atol=1e-16)
    same = quat.slerp(p, p, np.linspace(0, 1, 5))
    assert np.all(np.isfinite(same))
    np.testing.assert_allclose(same, np.tile(p, (5, 1)), atol=1e-16)
    np.testing.assert_allclose(quat.slerp(p, -p, 0.5), p, atol=1e-16)


def test_make_continuous(rng):
    q = random_quats(rng, 1000)
    c = quat.make_continuous(q)
    assert np.all(np.sum(c[1:] * c[:-1], axis=1) >= 0)
    np.testing.assert_array_equal(np.abs(c), np.abs(q))
    np.testing.assert_array_equal(c[0], q[0])
    batch = quat.make_continuous(random_quats(rng, 60).reshape(20, 3, 4))
    assert np.all(np.sum(batch[1:] * batch[:-1], axis=-1) >= 0)


def test_real_matrix_is_as_printed_and_reverses_products(rng):
    s, x, y, z = 1.0, 2.0, 3.0, 4.0
    expected = np.array([[s, -x, z, -y], [x, s, y, z], [-z, -y, s, x], [y, -z, -x, s]])
    np.testing.assert_array_equal(quat.to_real_matrix([s, x, y, z]), expected)
    p, q = rng.normal(size=(2, 30, 4))
    pq = quat.to_real_matrix(quat.multiply(p, q))
    np.testing.assert_allclose(pq, quat.to_real_matrix(q) @ quat.to_real_matrix(p), atol=1e-13)
    assert not np.allclose(pq, quat.to_real_matrix(p) @ quat.to_real_matrix(q))


def test_complex_matrix_keeps_product_order(rng):
    c = quat.to_complex_matrix([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(c, [[1 + 2j, 3 + 4j], [-3 + 4j, 1 - 2j]])
    p, q = rng.normal(size=(2, 30, 4))
    np.testing.assert_allclose(
        quat.to_complex_matrix(quat.multiply(p, q)), quat.to_complex_matrix(p) @ quat.to_complex_matrix(q), atol=1e-13
    )
    np.testing.assert_allclose(np.linalg.det(quat.to_complex_matrix(p)).real, quat.norm(p) ** 2, rtol=1e-12)


# --- usd-core's Gf as an independent reference ---------------------------------------------


def _gf_quat(q):
    from pxr import Gf

    return Gf.Quatd(float(q[0]), Gf.Vec3d(*map(float, q[1:])))


def _from_gf(g):
    return np.array([g.GetReal(), *g.GetImaginary()])


def test_products_match_gf_quatd(rng):
    for p, q in rng.normal(size=(50, 2, 4)):
        np.testing.assert_allclose(quat.multiply(p, q), _from_gf(_gf_quat(p) * _gf_quat(q)), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(quat.inverse(p), _from_gf(_gf_quat(p).GetInverse()), rtol=1e-13)
        np.testing.assert_allclose(quat.conjugate(p), _from_gf(_gf_quat(p).GetConjugate()), rtol=1e-15)


def test_rotation_matches_gf_rotation(rng):
    from pxr import Gf

    for q, v in zip(random_quats(rng, 50), rng.normal(size=(50, 3)), strict=True):
        gf = Gf.Rotation(_gf_quat(q))
        np.testing.assert_allclose(quat.rotate(q, v), gf.TransformDir(Gf.Vec3d(*v)), atol=1e-13)
        axis, angle = quat.to_axis_angle(q)
        gf_axis_angle = Gf.Rotation(Gf.Vec3d(*axis), float(np.degrees(angle)))
        np.testing.assert_allclose(abs(np.dot(_from_gf(gf_axis_angle.GetQuat()), q)), 1.0, atol=1e-13)
        # Gf matrices act on row vectors (v * M), so Gf's matrix is the transpose of ours.
        m = np.array(Gf.Matrix3d(gf))
        np.testing.assert_allclose(quat.to_matrix(q), m.T, atol=1e-14)


def test_slerp_matches_gf_slerp(rng):
    from pxr import Gf

    for p, q, u in zip(random_quats(rng, 40), random_quats(rng, 40), rng.uniform(0, 1, 40), strict=True):
        ref = _from_gf(Gf.Slerp(float(u), _gf_quat(p), _gf_quat(q)))
        assert rotation_angle_between(quat.slerp(p, q, u), ref) < 1e-12


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (2, 4), elements=st.floats(-1e6, 1e6, allow_subnormal=False)), st.floats(0, 1))
def test_slerp_property_unit_and_on_shortest_arc(pq, u):
    p, q = pq
    if min(np.linalg.norm(p), np.linalg.norm(q)) < 1e-100:
        return
    out = quat.slerp(p, q, u)
    assert abs(np.linalg.norm(out) - 1) <= 1e-12
    total = quat.angle(p, q)
    assert quat.angle(p, out) + quat.angle(out, q) == pytest.approx(total, abs=1e-9)


@pytest.mark.parametrize("m, fragment", [
    (np.zeros((3, 3)), "got a matrix with M Mᵀ off the identity by 1 (tolerance 0.0001) and det 0."),
    (-np.eye(3), "off the identity by 0 (tolerance 0.0001) and det -1."),
    (np.diag([1.0, 1.0, -1.0]), "and det -1."),
    (np.stack([np.eye(3), 1.01 * np.eye(3)]), "got matrix 1 with M Mᵀ off the identity by 0.0201"),
    (np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]]), "off the identity by 0.1 "),
], ids=["zeros", "minus-identity", "reflection", "scaled-second", "shear"])
def test_from_matrix_refuses_non_rotations(m, fragment):
    with pytest.raises(InvalidDataError, match=r"^Expected a rotation matrix \(orthonormal, det \+1\)") as info:
        quat.from_matrix(m)
    assert fragment in str(info.value)


def test_from_matrix_accepts_float32_rotations(rng):
    q = random_quats(rng, 200)
    m = Rotation.from_quat(wxyz_to_xyzw(q)).as_matrix().astype(np.float32)
    assert np.max(rotation_angle_between(quat.from_matrix(m), q)) < 1e-6
