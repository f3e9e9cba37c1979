"""The spline's block-tridiagonal solver against scipy's banded LAPACK solve; the spline without scipy."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.linalg import solve_banded
from scipy.spatial.transform import Rotation, RotationSpline

from quatanim import quat
from quatanim.rotation_spline import _BlockTridiagonal

SIZES = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 15, 16, 17, 31, 32, 33, 63, 64, 65, 100, 127, 128, 129, 1000, 1023,
         1024, 1025, 4097, 100_000]


def banded_form(lower, diag, upper):
    """The (11, 3N) band storage of ``scipy.linalg.solve_banded((5, 5), ...)``, entry by entry."""
    n = diag.shape[0]
    ab = np.zeros((11, 3 * n))
    for blocks, block_row, block_col in ((diag, 0, 0), (lower, 1, 0), (upper, 0, 1)):
        for r in range(3):
            for c in range(3):
                i = 3 * (np.arange(blocks.shape[0]) + block_row) + r
                j = 3 * (np.arange(blocks.shape[0]) + block_col) + c
                ab[5 + i - j, j] = blocks[:, r, c]
    return ab


def random_system(rng, n, fixed_fraction=0.0):
    """Block-diagonally dominant, with general (non-symmetric) blocks of very different scales per row."""
    scale = np.exp(rng.uniform(-3, 3, n))
    diag = scale[:, None, None] * (4.0 * np.eye(3) + rng.uniform(-1, 1, (n, 3, 3)))
    lower = scale[1:, None, None] * rng.uniform(-1, 1, (n - 1, 3, 3))
    upper = scale[:-1, None, None] * rng.uniform(-1, 1, (n - 1, 3, 3))
    # Rows decoupled to the identity, as the spline's fixed keys (ends and holds) are.
    fixed = rng.random(n) < fixed_fraction
    diag[fixed] = np.eye(3)
    lower[fixed[1:]] = 0.0
    upper[fixed[:-1]] = 0.0
    return lower, diag, upper


def relative_error(x, ref):
    return np.abs(x - ref).max() / np.abs(ref).max()


@pytest.mark.parametrize("n", SIZES)
def test_block_tridiagonal_solve_matches_solve_banded(rng, n):
    lower, diag, upper = random_system(rng, n)
    b = rng.normal(size=(n, 3)) * np.exp(rng.uniform(-2, 2, (n, 1)))
    ref = solve_banded((5, 5), banded_form(lower, diag, upper), b.ravel()).reshape(n, 3)
    assert relative_error(_BlockTridiagonal(lower, diag, upper).solve(b), ref) <= 1e-12


@pytest.mark.parametrize("n", [2, 3, 8, 33, 1000, 1025])
def test_one_factorization_solves_many_right_hand_sides_with_identity_rows(rng, n):
    lower, diag, upper = random_system(rng, n, fixed_fraction=0.3)
    inputs = [np.array(a) for a in (lower, diag, upper)]
    ab = banded_form(lower, diag, upper)
    system = _BlockTridiagonal(lower, diag, upper)
    for _ in range(3):
        b = rng.normal(size=(n, 3))
        before = b.copy()
        ref = solve_banded((5, 5), ab, b.ravel()).reshape(n, 3)
        assert relative_error(system.solve(b), ref) <= 1e-12
        np.testing.assert_array_equal(b, before)
    for given, kept in zip((lower, diag, upper), inputs, strict=True):
        np.testing.assert_array_equal(given, kept)


def test_spline_system_matches_solve_banded(rng):
    """The spline's own matrix (J and A blocks of large rotations, uneven spans), as key_rates builds it."""
    from quatanim.rotation_spline import rate_system

    n = 2001
    spans = np.exp(rng.uniform(-4, 4, n - 1))
    axes = rng.normal(size=(n - 1, 3))
    rotvecs = axes / np.linalg.norm(axes, axis=1, keepdims=True) * rng.uniform(0, np.pi, (n - 1, 1))
    ends = np.zeros(n, dtype=bool)
    ends[[0, -1]] = True  # the end keys are fixed
    lower, diag, upper = rate_system(spans, rotvecs, ends)
    inner = 4.0 * (1.0 / spans[:-1] + 1.0 / spans[1:])
    b = rng.normal(size=(n, 3)) * np.concatenate([[1.0], inner, [1.0]])[:, None]
    ref = solve_banded((5, 5), banded_form(lower, diag, upper), b.ravel()).reshape(n, 3)
    assert relative_error(_BlockTridiagonal(lower, diag, upper).solve(b), ref) <= 1e-12


def test_spline_works_without_scipy(tmp_path, rng):
    n = 50
    times = np.cumsum(rng.uniform(0.1, 3.0, n))
    keys = quat.normalize(rng.normal(size=(n, 4)))
    loop = keys.copy()
    loop[-1] = -loop[0]  # a closed loop, solved on the loop extended past its seam under extrapolate='cycle'
    grid = np.linspace(times[0], times[-1], 2001)
    period = times[-1] - times[0]
    np.savez(tmp_path / "in.npz", times=times, keys=keys, loop=loop, grid=grid)
    script = textwrap.dedent(f"""
        import sys
        sys.modules["scipy"] = None  # any import of scipy or of a submodule now raises ImportError
        import numpy as np
        from quatanim.interpolate import angular_velocities, sample_rotations
        data = np.load({str(tmp_path / "in.npz")!r})
        times, grid = data["times"], data["grid"]
        np.savez({str(tmp_path / "out.npz")!r},
                 spline=sample_rotations(times, data["keys"], grid, "spline"),
                 omega=angular_velocities(times, data["keys"], grid, "spline"),
                 cycle=sample_rotations(times, data["loop"], grid, "spline", "cycle"),
                 cycle_next=sample_rotations(times, data["loop"], grid + {period!r}, "spline", "cycle"),
                 cycle_keys=sample_rotations(times, data["loop"], times, "spline", "cycle"))
        print(",".join(sorted(name for name, module in sys.modules.items() if name.startswith("scipy") and module)))
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == ""  # no scipy module was loaded
    out = np.load(tmp_path / "out.npz")
    spline = RotationSpline(times, Rotation.from_quat(keys[:, [1, 2, 3, 0]]))
    assert np.max(quat.angle(out["spline"], spline(grid).as_quat()[:, [3, 0, 1, 2]])) <= 1e-9
    np.testing.assert_allclose(out["omega"], spline(grid).apply(spline(grid, 1)), atol=1e-9, rtol=1e-9)
    assert np.max(quat.angle(out["cycle_keys"], loop)) <= 1e-12
    assert np.max(quat.angle(out["cycle_next"], out["cycle"])) <= 1e-9
