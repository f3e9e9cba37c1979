"""Samples per second of quatanim's kernels against scipy and numpy-quaternion, in one process.

    pip install ".[bench]"
    python benchmarks/bench.py [--samples N] [--keys K] [--repeat R]

Workload (issue 7): 1,000 keys with random signs at non-uniform times, resampled
to 1,000,000 samples. The contenders run interleaved, R rounds of one run each,
on one core (numpy's element-wise kernels are single-threaded); each is
reported as the median wall time and median CPU time of its runs. Ratios are
against peers measured in the same run. Every contender's output is checked
against quatanim's, so a fast wrong answer cannot win: numpy-quaternion's squad
is compared on the segments where it is continuous (on the others its
shortest-path slerps switch sides mid-segment; those segments are counted).
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
import quaternion as npq
import scipy
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

import quatanim
from quatanim import quat
from quatanim.interpolate import sample_rotations, squad_controls
from _common import cpu_model, interleaved


def workload(keys: int, samples: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.2, 2.0, keys))
    steps = quat.from_axis_angle(rng.normal(size=(keys, 3)), rng.uniform(0.05, 1.5, keys))
    path = np.empty((keys, 4))
    path[0] = quat.identity()
    for k in range(1, keys):  # a wandering path (setup only, not timed)
        path[k] = quat.multiply(steps[k], path[k - 1])
    q = path * rng.choice([-1.0, 1.0], size=(keys, 1))
    grid = np.linspace(times[0], times[-1], samples)
    return times, q, grid


def squad_agreement(times, grid, ours, ref, keys) -> tuple[float, int, int]:
    """Largest disagreement on segments where numpy-quaternion is continuous; torn and total segments."""
    segment = np.clip(np.searchsorted(times, grid, side="right") - 1, 0, len(times) - 2)
    step_ours = quat.angle(ours[1:], ours[:-1])
    step_ref = quat.angle(ref[1:], ref[:-1])
    # numpy-quaternion's slerps take the shortest path: its inner slerp(a_i, b_i) goes the other way
    # wherever a_i . b_i < 0, and its curve then jumps where the outer slerp switches sides too.
    # Those segments, and any with a jump far beyond quatanim's steps, are set aside.
    a, b = squad_controls(times, quat.make_continuous(keys), wrap=False)
    flipped = np.flatnonzero(np.einsum("ij,ij->i", a, b) < 0)
    jumped = segment[1:][step_ref > 4.0 * step_ours + 1e-6]
    torn = np.union1d(flipped, jumped)
    keep = ~np.isin(segment, torn)
    error = float(np.max(quat.angle(ours[keep], ref[keep])))
    return error, int(torn.size), len(times) - 1


def angle_error(a, b) -> float:
    return float(np.max(quat.angle(a, b)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--keys", type=int, default=1_000)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    times, q, grid = workload(args.keys, args.samples)
    continuous = quat.make_continuous(q)
    xyzw = q[:, [1, 2, 3, 0]]

    def scipy_slerp():
        return Slerp(times, Rotation.from_quat(xyzw))(grid).as_quat()[:, [3, 0, 1, 2]]

    R = npq.as_quat_array(continuous)

    def npq_slerp():
        i = np.clip(np.searchsorted(times, grid, side="right") - 1, 0, len(times) - 2)
        tau = (grid - times[i]) / (times[i + 1] - times[i])
        return npq.as_float_array(np.slerp_vectorized(R[i], R[i + 1], tau))  # numpy-quaternion registers this ufunc

    def npq_squad():
        return npq.as_float_array(npq.squad(R, times, grid))

    def scipy_spline():
        return RotationSpline(times, Rotation.from_quat(xyzw))(grid).as_quat()[:, [3, 0, 1, 2]]

    contenders = {
        "quatanim slerp": lambda: sample_rotations(times, q, grid, "slerp"),
        "quatanim nlerp": lambda: sample_rotations(times, q, grid, "nlerp"),
        "quatanim squad": lambda: sample_rotations(times, q, grid, "squad"),
        "scipy Slerp": scipy_slerp,
        "numpy-quaternion slerp": npq_slerp,
        "numpy-quaternion squad": npq_squad,
        "quatanim spline": lambda: sample_rotations(times, q, grid, "spline"),
        "scipy RotationSpline": scipy_spline,
    }
    wall, cpu, results = interleaved(contenders, args.repeat)
    for peer, ours in (("scipy Slerp", "quatanim slerp"), ("numpy-quaternion slerp", "quatanim slerp"),
                       ("scipy RotationSpline", "quatanim spline")):
        error = angle_error(results[peer], results[ours])
        assert error < 1e-8, f"{peer} and {ours} disagree by {error:.3g} rad"
    error, torn, segments = squad_agreement(times, grid, results["quatanim squad"], results["numpy-quaternion squad"],
                                             q)
    assert error < 1e-8, f"numpy-quaternion squad and quatanim squad disagree by {error:.3g} rad"
    assert torn < 0.5 * segments, f"numpy-quaternion's squad tears in {torn} of {segments} segments"
    squad_note = (f"squad agrees with numpy-quaternion's to {error:.1e} rad on the {segments - torn} of {segments} "
                  f"segments where numpy-quaternion is continuous (it tears in {torn})")
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"numpy-quaternion {npq.__version__}, quatanim {quatanim.__version__}, {platform.machine()}")
    print(f"cpu: {cpu_model()}")
    print(f"{args.keys:,} keys -> {args.samples:,} samples, median of {args.repeat} interleaved runs")
    print(f"  {'':26s} {'wall M/s':>9s} {'cpu M/s':>9s}")
    for name in contenders:
        print(f"  {name:26s} {args.samples / wall[name] / 1e6:9.2f} {args.samples / cpu[name] / 1e6:9.2f}")
    print("ratios (wall; cpu):")
    pairs = (("quatanim slerp", "scipy Slerp", 12.0), ("quatanim slerp", "numpy-quaternion slerp", None),
             ("quatanim nlerp", "scipy Slerp", None), ("quatanim squad", "numpy-quaternion squad", 4.0),
             ("quatanim spline", "scipy RotationSpline", None))
    for ours, peer, target in pairs:
        goal = f"  (target >= {target:g}x)" if target else ""
        print(f"  {ours} / {peer}: {wall[peer] / wall[ours]:6.2f}x; {cpu[peer] / cpu[ours]:6.2f}x{goal}")
    print(squad_note)


if __name__ == "__main__":
    main()
