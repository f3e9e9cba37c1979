"""The C2 spline's linear algebra at many keys: quatanim's numpy solver against scipy's banded LAPACK solve.

    pip install ".[bench]"
    python benchmarks/spline_solve.py [--keys 1000 100000 1000000] [--repeat R]

Per key count, on the spline's own system (random rotations up to a half turn, spans
over two decades) and interleaved over R rounds (median wall and CPU seconds):

- the linear algebra of one spline fit, ten solves of one matrix (scipy's iteration cap):
  quatanim's block cyclic reduction (one factorization, ten solves) against ten
  ``scipy.linalg.solve_banded`` calls on the (11, 3N) band, its construction included,
  as the spline did before;
- the whole fit: the spline's coefficients against constructing scipy's ``RotationSpline``.

Every result is checked against the peer's, so a fast wrong answer cannot win.
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
import scipy
from scipy.linalg import solve_banded
from scipy.spatial.transform import Rotation, RotationSpline

from quatanim import quat
from quatanim.rotation_spline import _BlockTridiagonal, _coefficients, rate_system
from _common import cpu_model, interleaved

SOLVES = 10


def spline_system(rng, n):
    spans = np.exp(rng.uniform(-2.3, 2.3, n - 1))
    axes = rng.normal(size=(n - 1, 3))
    rotvecs = axes / np.linalg.norm(axes, axis=1, keepdims=True) * rng.uniform(0, np.pi, (n - 1, 1))
    ends = np.zeros(n, dtype=bool)
    ends[[0, -1]] = True
    lower, diag, upper = rate_system(spans, rotvecs, ends)
    inner = 4.0 * (1.0 / spans[:-1] + 1.0 / spans[1:])
    rhs = [rng.normal(size=(n, 3)) * np.concatenate([[1.0], inner, [1.0]])[:, None] for _ in range(SOLVES)]
    return lower, diag, upper, rhs


def banded(diag, lower, upper):
    """The band storage the spline built for scipy (its former ``_banded``)."""
    n = diag.shape[0]
    ab = np.zeros((11, 3 * n))
    rows = np.arange(3)[:, None]
    cols = np.arange(3)[None, :]
    for blocks, row_shift, col_shift in ((diag, 0, 0), (lower, 1, 0), (upper, 0, 1)):
        k = np.arange(blocks.shape[0])[:, None, None]
        i = 3 * (k + row_shift) + rows
        j = 3 * (k + col_shift) + cols
        ab[5 + i - j, j] = blocks
    return ab


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keys", type=int, nargs="+", default=[1_000, 10_000, 100_000, 1_000_000])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"{platform.machine()}")
    print(f"cpu: {cpu_model()}")
    print(f"median of {args.repeat} interleaved runs; seconds wall (cpu)")
    rng = np.random.default_rng(0)
    for n in args.keys:
        lower, diag, upper, rhs = spline_system(rng, n)
        times = np.cumsum(rng.uniform(0.2, 2.0, n))
        keys = quat.make_continuous(quat.normalize(rng.normal(size=(n, 4))))
        xyzw = Rotation.from_quat(keys[:, [1, 2, 3, 0]])
        holds = np.zeros(n - 1, dtype=bool)

        def ours(lower=lower, diag=diag, upper=upper, rhs=rhs):
            system = _BlockTridiagonal(lower, diag, upper)
            return [system.solve(b) for b in rhs]

        def theirs(lower=lower, diag=diag, upper=upper, rhs=rhs):
            ab = banded(diag, lower, upper)
            return [solve_banded((5, 5), ab, b.ravel()).reshape(-1, 3) for b in rhs]

        contenders = {
            "quatanim solver": ours,
            "scipy solve_banded": theirs,
            "quatanim spline fit": lambda times=times, keys=keys, holds=holds: _coefficients(np.diff(times), keys,
                                                                                            holds),
            "scipy RotationSpline fit": lambda times=times, xyzw=xyzw: RotationSpline(times, xyzw),
        }
        wall, cpu, results = interleaved(contenders, args.repeat)
        error = max(np.abs(x - r).max() / np.abs(r).max()
                    for x, r in zip(results["quatanim solver"], results["scipy solve_banded"], strict=True))
        assert error <= 1e-12, f"the solvers disagree by {error:.3g} (relative)"
        fit = results["scipy RotationSpline fit"]
        # scipy's rate at key i is the start rate of segment i: quatanim's third coefficient.
        scipy_rates = fit.interpolator.c[2]
        rate_error = np.abs(results["quatanim spline fit"][2] - scipy_rates).max() / np.abs(scipy_rates).max()
        assert rate_error <= 1e-9, f"the key rates disagree by {rate_error:.3g} (relative)"
        print(f"{n:,} keys ({SOLVES} solves agree to {error:.1e}, key rates to {rate_error:.1e}):")
        for name in contenders:
            print(f"  {name:26s} {wall[name]:8.3f} ({cpu[name]:.3f})")
        for ours_name, peer in (("quatanim solver", "scipy solve_banded"),
                                ("quatanim spline fit", "scipy RotationSpline fit")):
            print(f"  {ours_name} / {peer}: {wall[peer] / wall[ours_name]:5.2f}x wall; "
                  f"{cpu[peer] / cpu[ours_name]:5.2f}x cpu")


if __name__ == "__main__":
    main()
