"""Euler angles against scipy; the lecture's drawbacks; unwrapping; rotations between vectors."""

import json
import warnings

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from quatanim import euler, quat
from quatanim.cli import main
from quatanim.euler import GimbalLockWarning

from helpers import random_quats, rotation_angle_between, wxyz_to_xyzw, xyzw_to_wxyz


def test_there_are_24_sequences():
    assert len(euler.SEQUENCES) == 24 and len(set(euler.SEQUENCES)) == 24


@pytest.mark.parametrize("seq", euler.SEQUENCES)
def test_from_euler_matches_scipy(rng, seq):
    angles = rng.uniform(-np.pi, np.pi, size=(500, 3))
    ref = xyzw_to_wxyz(Rotation.from_euler(seq, angles).as_quat())
    assert rotation_angle_between(euler.from_euler(angles, seq), ref).max() < 1e-14


@pytest.mark.parametrize("seq", euler.SEQUENCES)
def test_to_euler_matches_scipy_and_round_trips(rng, seq):
    q = random_quats(rng, 500)
    ours = euler.to_euler(q, seq)
    np.testing.assert_allclose(ours, Rotation.from_quat(wxyz_to_xyzw(q)).as_euler(seq), atol=1e-12)
    assert rotation_angle_between(euler.from_euler(ours, seq), q).max() < 1e-13
    degrees = euler.to_euler(q, seq, degrees=True)
    np.testing.assert_allclose(degrees, np.degrees(ours), atol=1e-10)
    middle = ours[:, 1]
    if seq[0].lower() == seq[2].lower():
        assert np.all((middle >= 0) & (middle <= np.pi))
    else:
        assert np.all(np.abs(middle) <= np.pi / 2)


@pytest.mark.parametrize("seq", euler.SEQUENCES)
@pytest.mark.parametrize("lock", ["low", "high"])
def test_gimbal_lock_warns_and_still_reproduces(rng, seq, lock):
    proper = seq[0].lower() == seq[2].lower()
    middle = {("low", True): 0.0, ("high", True): np.pi, ("low", False): -np.pi / 2, ("high", False): np.pi / 2}[lock, proper]
    angles = np.column_stack([rng.uniform(-3, 3, 50), np.full(50, middle), rng.uniform(-3, 3, 50)])
    q = euler.from_euler(angles, seq)
    with pytest.warns(GimbalLockWarning, match="Gimbal lock in 50 rotation"):
        ours = euler.to_euler(q, seq)
    assert rotation_angle_between(euler.from_euler(ours, seq), q).max() < 1e-7
    np.testing.assert_allclose(ours[:, 2], 0.0)  # the third angle of the sequence is zeroed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = Rotation.from_quat(wxyz_to_xyzw(q)).as_euler(seq)
    np.testing.assert_allclose(np.cos(ours), np.cos(ref), atol=1e-6)
    np.testing.assert_allclose(np.sin(ours), np.sin(ref), atol=1e-6)


def test_no_warning_away_from_gimbal_lock(rng):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        euler.to_euler(euler.from_euler([0.1, 0.2, 0.3], "XYZ"), "XYZ")


def test_bad_sequence_is_refused():
    for bad in ("XXY", "xyZ", "XY", "abc"):
        with pytest.raises(ValueError, match="Expected `seq` to be three axes"):
            euler.from_euler([0, 0, 0], bad)


# --- the lecture's matrix and the drawbacks of Euler angles -----------------------------------


def _lecture_factors(alpha, beta, gamma):
    """The three matrices as printed in the lecture (rotations-and-quaternions.txt, lines 8-20)."""
    ca, sa, cb, sb, cg, sg = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta), np.cos(gamma), np.sin(gamma)
    # "R(α, β, γ) = cosα sinα 0 / − sinα cosα 0 / 0 0 1"  # noqa: RUF003 - quoted as printed
    rz = np.array([[ca, sa, 0.0], [-sa, ca, 0.0], [0.0, 0.0, 1.0]])
    # "cosβ 0 − sinβ / 0 1 0 / sinβ 0 cosβ"  # noqa: RUF003 - quoted as printed
    ry = np.array([[cb, 0.0, -sb], [0.0, 1.0, 0.0], [sb, 0.0, cb]])
    # "1 0 0 / 0 cos γ sin γ / 0 − sin γ cos γ"  # noqa: RUF003 - quoted as printed
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cg, sg], [0.0, -sg, cg]])
    return rz, ry, rx


@pytest.mark.parametrize("angles", [(0.3, -0.7, 1.1), (2.9, 1.4, -2.2), (-1.0, 0.0, 0.5)])
def test_lecture_matrix_is_the_printed_product_element_by_element(angles):
    rz, ry, rx = _lecture_factors(*angles)
    printed = rz @ ry @ rx
    m = euler.lecture_matrix(*angles)
    for row in range(3):
        for col in range(3):
            assert m[row, col] == pytest.approx(printed[row, col], abs=1e-15), (row, col)


def test_each_printed_factor_is_a_frame_rotation():
    # Turning the frame by +t about an axis turns coordinates by -t: each factor is the lecture's
    # passive matrix, the transpose of scipy's active one.
    t = 0.4
    rz, ry, rx = _lecture_factors(t, t, t)
    np.testing.assert_allclose(rz, Rotation.from_euler("z", t).as_matrix().T, atol=1e-16)
    np.testing.assert_allclose(ry, Rotation.from_euler("y", t).as_matrix().T, atol=1e-16)
    np.testing.assert_allclose(rx, Rotation.from_euler("x", t).as_matrix().T, atol=1e-16)
    np.testing.assert_allclose(euler.lecture_matrix(t, 0.0, 0.0), rz, atol=1e-16)
    np.testing.assert_allclose(euler.lecture_matrix(0.0, t, 0.0), ry, atol=1e-16)
    np.testing.assert_allclose(euler.lecture_matrix(0.0, 0.0, t), rx, atol=1e-16)


def test_lecture_matrix_equals_the_documented_scipy_sequences(rng):
    a, b, c = rng.uniform(-np.pi, np.pi, size=3)
    m = euler.lecture_matrix(a, b, c)
    np.testing.assert_allclose(m, Rotation.from_euler("zyx", [a, b, c]).inv().as_matrix(), atol=1e-15)
    np.testing.assert_allclose(m, Rotation.from_euler("xyz", [-c, -b, -a]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(m, quat.to_matrix(euler.from_euler([-a, -b, -c], "ZYX")), atol=1e-15)
    # Broadcasting over arrays of angles.
    many = euler.lecture_matrix(np.full(5, a), b, np.linspace(-1, 1, 5))
    assert many.shape == (5, 3, 3)
    np.testing.assert_allclose(many[0], euler.lecture_matrix(a, b, -1.0), atol=0)


def test_euler_angles_depend_on_the_order_and_the_frame():
    angles = np.radians([30.0, 45.0, 60.0])
    orders = {seq: euler.from_euler(angles, seq) for seq in ("XYZ", "ZYX", "xyz", "zyx")}
    assert quat.angle(orders["XYZ"], orders["ZYX"]) > 0.1  # order matters
    assert quat.angle(orders["XYZ"], orders["xyz"]) > 0.1  # frame matters
    # ...and intrinsic XYZ is extrinsic zyx with the angles reversed.
    assert quat.angle(orders["XYZ"], euler.from_euler(angles[::-1], "zyx")) < 1e-15


def test_gimbal_lock_loses_a_degree_of_freedom(rng):
    # At beta = +90 degrees the lecture's matrix depends only on alpha + gamma, at -90 on alpha - gamma.
    a, c = rng.uniform(-3, 3, size=2)
    shift = 0.7
    locked = euler.lecture_matrix(a, np.pi / 2, c)
    np.testing.assert_allclose(euler.lecture_matrix(a + shift, np.pi / 2, c - shift), locked, atol=1e-15)
    locked = euler.lecture_matrix(a, -np.pi / 2, c)
    np.testing.assert_allclose(euler.lecture_matrix(a + shift, -np.pi / 2, c + shift), locked, atol=1e-15)
    assert not np.allclose(euler.lecture_matrix(a + shift, 1.2, c - shift), euler.lecture_matrix(a, 1.2, c))


def test_inverse_problem_has_two_answers():
    angles = np.radians([[10.0, 20.0, 30.0]])
    other = np.radians([[190.0, 160.0, 210.0]])  # (a + 180, 180 - b, c + 180)
    assert quat.angle(euler.from_euler(angles, "XYZ"), euler.from_euler(other, "XYZ")) < 1e-14


# --- unwrapping ------------------------------------------------------------------------------


@pytest.mark.parametrize("seq", ["XYZ", "zxy", "ZXZ", "yxy"])
def test_unwrap_removes_jumps_and_keeps_rotations(rng, seq):
    t = np.linspace(0, 1, 400)
    spin = euler.from_euler(np.column_stack([6 * np.pi * t, 1.2 * np.sin(3 * t) + 0.3, 4 * np.pi * t]), seq)
    wrapped = euler.to_euler(spin, seq, degrees=True, warn=False)
    assert np.abs(np.diff(wrapped, axis=0)).max() > 300  # the naive curve jumps by ~360 degrees
    smooth = euler.unwrap(wrapped, seq, degrees=True)
    assert np.abs(np.diff(smooth, axis=0)).max() < 10
    assert rotation_angle_between(euler.from_euler(smooth, seq, degrees=True), spin).max() < 1e-12


def test_unwrap_takes_the_equivalent_triple_when_it_is_closer():
    seq = "XYZ"
    # Pitch sweeping through 90 degrees: to_euler folds it back (b stays <= 90) and flips a and c by 180.
    pitch = np.radians(np.linspace(60, 120, 61))
    q = euler.from_euler(np.column_stack([np.full(61, 0.3), pitch, np.full(61, -0.2)]), seq)
    raw = euler.to_euler(q, seq, warn=False)
    assert np.abs(np.diff(raw, axis=0)).max() > 2.0
    smooth = euler.unwrap(raw, seq)
    np.testing.assert_allclose(smooth[:, 1], pitch, atol=1e-9)
    np.testing.assert_allclose(smooth[:, 0], 0.3, atol=1e-9)
    assert rotation_angle_between(euler.from_euler(smooth, seq), q).max() < 1e-12


# --- rotations between vectors ---------------------------------------------------------------


def test_rotation_between_x_and_y():
    q = quat.rotation_between([1, 0, 0], [0, 1, 0])
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-16)
    np.testing.assert_allclose(quat.rotate(q, [1, 0, 0]), [0, 1, 0], atol=1e-15)


def test_rotation_between_random_parallel_and_antiparallel(rng):
    a = rng.normal(size=(300, 3))
    b = np.concatenate([rng.normal(size=(100, 3)), 3 * a[100:200], -2 * a[200:]])
    q = quat.rotation_between(a, b)
    unit_b = b / np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_allclose(quat.rotate(q, a / np.linalg.norm(a, axis=1, keepdims=True)), unit_b, atol=1e-12)
    angle = np.arccos(np.clip(np.sum(a * b, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1), -1, 1))
    np.testing.assert_allclose(quat.to_axis_angle(q)[1], angle, atol=1e-7)  # the shortest arc
    nearly = quat.rotation_between([1, 0, 0], [-1, 1e-9, 0])
    np.testing.assert_allclose(quat.rotate(nearly, [1, 0, 0]), [-1, 1e-9, 0], atol=1e-8)


def test_rotations_between_is_the_whole_family():
    a, b = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    phi = np.linspace(0, 2 * np.pi, 37)[:-1]
    family = quat.rotations_between(a, b, phi)
    np.testing.assert_allclose(quat.rotate(family, a), np.tile(b, (36, 1)), atol=1e-15)
    s = np.sqrt(0.5)
    closed_form = np.column_stack([np.cos(phi / 2) * s, np.sin(phi / 2) * s, np.sin(phi / 2) * s, np.cos(phi / 2) * s])
    np.testing.assert_allclose(family, closed_form, atol=1e-15)
    pairwise = quat.angle(family[:, None], family[None, :])
    assert pairwise[~np.eye(36, dtype=bool)].min() > 0.1  # distinct rotations
    # Every rotation taking a to b is in the family: a random one is found at its spin angle.
    other = quat.multiply(quat.from_axis_angle(b, 1.234), quat.rotation_between(a, b))
    assert quat.angle(quat.rotations_between(a, b, [1.234])[0], other) < 1e-15


# --- Euler in JSON ---------------------------------------------------------------------------


def test_euler_tracks_are_read_like_scipy(tmp_path):
    angles = [[0, 0, 0], [90, 0, 0], [90, 45, 10], [400, -30, 5]]
    doc = {"tracks": [{"name": "a", "times": [0, 1, 2, 3], "euler": {"order": "zxy", "degrees": True, "angles": angles}}]}
    src = tmp_path / "in.json"
    src.write_text(json.dumps(doc))
    result = CliRunner().invoke(main, ["resample", str(src), "-o", "-"], catch_exceptions=False)
    out = np.array(json.loads(result.stdout)["tracks"][0]["rotations"])
    ref = xyzw_to_wxyz(Rotation.from_euler("zxy", angles, degrees=True).as_quat())
    assert rotation_angle_between(out, ref).max() < 1e-14


def test_rotation_format_euler_writes_unwrapped_angles(tmp_path):
    times = np.arange(0, 48.0, 4)
    q = quat.from_axis_angle(np.tile([0.2, 0.1, 1.0], (len(times), 1)), np.radians(40.0) * times / 4)
    src = tmp_path / "in.json"
    src.write_text(json.dumps({"tracks": [{"name": "spin", "times": times.tolist(), "rotations": q.tolist()}]}))
    result = CliRunner().invoke(main, ["resample", str(src), "-o", "-", "--rotation-format", "euler:XYZ"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    track = json.loads(result.stdout)["tracks"][0]
    assert "rotations" not in track and track["euler"]["order"] == "XYZ" and track["euler"]["degrees"] is True
    angles = np.array(track["euler"]["angles"])
    assert np.abs(np.diff(angles, axis=0)).max() < 30  # no 360-degree jumps
    ref = Rotation.from_quat(wxyz_to_xyzw(quat.normalize(np.array(q))))
    dense = Rotation.from_euler("XYZ", angles, degrees=True)
    # compare at key times (every 4th sample)
    assert np.max((dense[::4].inv() * ref).magnitude()) < 1e-9
    # and the Euler output reads back as the same rotations
    (tmp_path / "e.json").write_text(result.stdout)
    back = CliRunner().invoke(main, ["resample", str(tmp_path / "e.json"), "-o", "-"], catch_exceptions=False)
    again = np.array(json.loads(back.stdout)["tracks"][0]["rotations"])
    assert rotation_angle_between(again, xyzw_to_wxyz(dense.as_quat())).max() < 1e-12
