"""What checking the reduced curve as the output file holds it costs: keys and time, float64 against glTF and USD.

For each CMU clip (and a constructed 333 s track, where float32 seconds matter) the library call
``reduction.reduce_animation`` runs with ``format=None`` (float64, the JSON semantics), ``"gltf"``
(float32 seconds and values) and ``"usd"`` (a new stage: quatd/double3, or a skeleton's
quatf[]/float3[]/half3[] for a clip with a hierarchy), interleaved, >= 5 rounds.
Prints the CPU model, key counts, median CPU and wall seconds with their ranges, and the ratios to float64.

    PYTHONPATH=$PWD python benchmarks/reduce_storage.py [--repeat 5] [CLIP.bvh ...]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from _common import cpu_model, interleaved

from quatanim import io
from quatanim.model import Animation, Track
from quatanim.reduction import reduce_animation

ASSETS = Path(os.environ.get("QUATANIM_TEST_ASSETS") or Path(__file__).resolve().parents[2] / "shared" / "assets")
TARGETS = (None, "gltf", "usd")


def long_fast_track(n: int = 20000) -> Animation:
    frames = np.arange(n, dtype=np.float64)
    rotvec = np.stack([0.01 * np.sin(frames / 13), np.zeros(n), 0.05 * frames + 0.02 * np.sin(frames / 7)], axis=1)
    keys = Rotation.from_rotvec(rotvec).as_quat()[:, [3, 0, 1, 2]]
    return Animation([Track("fast", frames, keys)], 60.0)


def measure(name: str, animation: Animation, repeat: int) -> None:
    contenders = {str(t): (lambda t=t: reduce_animation(animation, format=t)) for t in TARGETS}
    wall: dict[str, list[float]] = {n: [] for n in contenders}
    cpu: dict[str, list[float]] = {n: [] for n in contenders}
    results = {}
    for _ in range(repeat):  # one round at a time, to keep each round's figures for the ranges
        w, c, results = interleaved(contenders, 1)
        for n in contenders:
            wall[n].append(w[n])
            cpu[n].append(c[n])
    base_cpu = statistics.median(cpu["None"])
    for n in contenders:
        keys = results[n].keys_out
        print(f"{name:24} {n:5} keys {results[n].keys_in:7} -> {keys:7}  "
              f"cpu {statistics.median(cpu[n]):.4f} s [{min(cpu[n]):.4f}, {max(cpu[n]):.4f}]  "
              f"wall {statistics.median(wall[n]):.4f} s [{min(wall[n]):.4f}, {max(wall[n]):.4f}]  "
              f"cpu x{statistics.median(cpu[n]) / base_cpu:.2f}  keys x{keys / results['None'].keys_out:.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clips", nargs="*", type=Path)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    clips = args.clips or sorted((ASSETS / "bvh").glob("cmu_*.bvh"))
    print(f"CPU: {cpu_model()}; python {sys.version.split()[0]}; medians of {args.repeat} interleaved rounds")
    measure("long fast track (333 s)", long_fast_track(), args.repeat)
    for clip in clips:
        measure(clip.name, io.load(str(clip)), args.repeat)


if __name__ == "__main__":
    main()
