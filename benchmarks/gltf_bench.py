"""glTF -> glTF against JSON -> JSON, per output sample, in the same run.

    PYTHONPATH=. python benchmarks/gltf_bench.py [--tracks T] [--keys K] [--fps F] [--runs R]

The same animation (T tracks of K keys, rotations + translations, 1 key per second)
is saved once as quatanim JSON and once as a .glb (a file quatanim created, so the
glTF run is a real rewrite: the source asset is reloaded and repacked). Each run reads,
resamples at F fps (the JSON one on the same grid in its own time codes) and writes,
in this process, the two formats interleaved. Reported: medians over R runs of wall
and CPU time, per output sample, and their ratio. The CPU model is printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import numpy as np

from quatanim.io import gltf, jsonio
from quatanim.model import Animation, Track
from _common import cpu_model


def make_animation(tracks: int, keys: int, rng: np.random.Generator) -> Animation:
    out = []
    times = np.arange(keys, dtype=np.float64)
    for index in range(tracks):
        q = rng.normal(size=(keys, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        out.append(Track(f"joint{index}", times, rotations=q, translations=rng.normal(size=(keys, 3))))
    return Animation(out, time_codes_per_second=1.0)


def timed(step) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    step()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracks", type=int, default=50)
    parser.add_argument("--keys", type=int, default=400)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(7)
    animation = make_animation(args.tracks, args.keys, rng)
    with tempfile.TemporaryDirectory() as folder:
        json_in, json_out = os.path.join(folder, "in.json"), os.path.join(folder, "out.json")
        glb_in, glb_out = os.path.join(folder, "in.glb"), os.path.join(folder, "out.glb")
        jsonio.write(animation, json_in)
        gltf.write(animation, glb_in)

        def json_run() -> None:
            source = jsonio.read(json_in)
            jsonio.write(source.resample(fps=args.fps), json_out)

        def gltf_run() -> None:
            source = gltf.read(glb_in)
            gltf.write(gltf.resample(source, fps=args.fps), glb_out)

        samples = args.tracks * len(gltf.read(glb_in).grid(fps=args.fps))
        results: dict[str, list[tuple[float, float]]] = {"json": [], "gltf": []}
        json_run(), gltf_run()  # warm-up: imports, caches
        for _ in range(args.runs):
            results["json"].append(timed(json_run))
            results["gltf"].append(timed(gltf_run))
    print(f"CPU: {cpu_model()}; Python {sys.version.split()[0]}; numpy {np.__version__}")
    print(f"{args.tracks} tracks x {args.keys} keys -> {samples:,} samples per run, median of {args.runs} interleaved")
    medians, cpus = {}, {}
    for name, runs in results.items():
        wall = statistics.median(r[0] for r in runs)
        cpu = statistics.median(r[1] for r in runs)
        medians[name], cpus[name] = wall, cpu
        print(f"  {name:5} -> {name:5}: wall {wall * 1e3:8.1f} ms  cpu {cpu * 1e3:8.1f} ms  "
              f"{wall / samples * 1e9:7.1f} ns/sample")
    print(f"  glTF / JSON: wall {medians['gltf'] / medians['json']:.3f}, cpu {cpus['gltf'] / cpus['json']:.3f} "
          "(below 1: glTF is faster)")


if __name__ == "__main__":
    main()
