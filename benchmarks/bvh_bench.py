"""BVH parse speed: quatanim.io.bvh against BVH readers from PyPI, in one process.

    pip install ".[bench]"          # bvhio and bvh are benchmark references only
    python benchmarks/bvh_bench.py [--repeat R] [FILE.bvh ...]

Default clips: the shared CMU/bvhtools/bvhtoolbox clips (``$QUATANIM_TEST_ASSETS/bvh``,
default ``<repo>/../shared/assets/bvh``).

Contenders, each reading the file from disk:

* ``quatanim read``: the full reader, giving one quaternion track per joint and
  the hierarchy (what ``quatanim resample`` uses);
* ``bvhio`` (``bvhio.readAsBvh``): bvhio's reader, the like-for-like: a joint tree whose
  keyframes hold a position and a quaternion (converted from the Euler channels);
* ``bvh``: the ``bvh`` package's ``Bvh(text)`` plus ``float`` of every frame
  value (it only tokenizes by itself).

Before timing, every contender's root positions are checked against
quatanim's, so a fast wrong answer cannot win. Timing: R rounds, each running
every contender once on the clip (interleaved, so load on a shared machine hits
all alike; the order rotates from round to round, so none always runs right
after another's allocations). Printed per clip and contender: the median
[min-max] of wall and CPU time, MB/s and frames/s from the wall median, and
quatanim's speed as a multiple of each peer's, in wall and in CPU time (the
ratio of the medians). The CPU model, the load average and the versions head
the output, so one run is a complete record.
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from quatanim.io import bvh as qbvh
from _common import cpu_model

ROOT = Path(__file__).resolve().parent.parent


def default_clips() -> list[Path]:
    assets = Path(os.environ.get("QUATANIM_TEST_ASSETS", ROOT.parent / "shared" / "assets")) / "bvh"
    return sorted(assets.glob("*.bvh"))


def quatanim_read(path: str):
    animation = qbvh.read(path)
    root = animation.tracks[0]
    return len(root), root.translations


def bvhio_raw(path: str):
    import bvhio

    container = bvhio.readAsBvh(path)
    keys = container.Root.Keyframes
    return len(keys), np.array([list(k.Position) for k in keys])


def bvh_package(path: str):
    import bvh

    with open(path) as handle:
        mocap = bvh.Bvh(handle.read())
    frames = [[float(v) for v in frame] for frame in mocap.frames]
    return len(frames), np.array(frames)[:, :3]


CONTENDERS = {
    "quatanim read": quatanim_read,
    "bvhio": bvhio_raw,
    "bvh": bvh_package,
}


def check(path: Path) -> list[str]:
    """Contenders whose frame count and root positions agree with quatanim's (others are left out)."""
    frames, positions = quatanim_read(str(path))
    agreed = []
    for name, read in CONTENDERS.items():
        try:
            count, theirs = read(str(path))
        except Exception as exc:  # a peer that cannot read a clip is reported, not fatal
            print(f"  {name}: cannot read {path.name} ({type(exc).__name__}: {exc})")
            continue
        if count != frames:
            print(f"  {name}: {count} frames, quatanim {frames}; left out")
            continue
        # Both peers report the root's raw position channels; allow for a reader that adds the OFFSET.
        offset = np.asarray(qbvh.read(str(path)).source["hierarchy"].joints[0].offset)
        if not (np.allclose(theirs, positions, atol=1e-4) or np.allclose(theirs, positions + offset, atol=1e-4)):
            print(f"  {name}: root positions differ from quatanim's on {path.name}; left out")
            continue
        agreed.append(name)
    return agreed


def measure(path: Path, names: list[str], repeat: int) -> dict[str, tuple[list[float], list[float]]]:
    """Wall and CPU seconds of each contender's `repeat` interleaved reads of `path`."""
    wall: dict[str, list[float]] = {n: [] for n in names}
    cpu: dict[str, list[float]] = {n: [] for n in names}
    for round_ in range(repeat):
        for name in names[round_ % len(names):] + names[:round_ % len(names)]:
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            CONTENDERS[name](str(path))
            cpu[name].append(time.process_time() - start_cpu)
            wall[name].append(time.perf_counter() - start_wall)
    return {n: (wall[n], cpu[n]) for n in names}


def spread(samples: list[float]) -> str:
    """``median [min-max]`` in milliseconds."""
    return f"{statistics.median(samples) * 1e3:7.2f} [{min(samples) * 1e3:.2f}-{max(samples) * 1e3:.2f}]"


def motion_block(path: Path) -> bytes:
    data = path.read_bytes()
    time_line = data.index(b"Frame Time")
    return data[data.index(b"\n", time_line) + 1:]


NUMBER_PARSERS = {
    "quatanim parse_numbers": lambda block: qbvh.parse_numbers(block)[0],
    "np.array(split, float)": lambda block: np.array(block.split(), dtype=np.float64),
    "np.loadtxt": lambda block: np.loadtxt(io.BytesIO(block), dtype=np.float64).ravel(),
}


def measure_numbers(clips: list[Path], repeat: int) -> None:
    """The MOTION numbers alone, to one flat array: the choice of conversion (all must agree exactly)."""
    blocks = [motion_block(p) for p in clips]
    for block in blocks:
        reference = NUMBER_PARSERS["np.array(split, float)"](block)
        for name, parse in NUMBER_PARSERS.items():
            if not np.array_equal(parse(block), reference):
                raise SystemExit(f"{name} disagrees with float() on the MOTION numbers")
    cpu: dict[str, list[float]] = {n: [] for n in NUMBER_PARSERS}
    for _ in range(repeat):
        for name, parse in NUMBER_PARSERS.items():
            start = time.process_time()
            for block in blocks:
                parse(block)
            cpu[name].append(time.process_time() - start)
    megabytes = sum(len(b) for b in blocks) / 1e6
    ours = statistics.median(cpu["quatanim parse_numbers"])
    print(f"\nMOTION numbers only, all clips ({megabytes:.1f} MB), median CPU time:")
    for name, times in cpu.items():
        median = statistics.median(times)
        print(f"  {name:24s} {median * 1e3:8.1f} ms {megabytes / median:8.1f} MB/s  "
              f"({median / ours:.1f}x quatanim's time)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    clips = args.files or default_clips()
    if not clips:
        raise SystemExit("no BVH clips found: give files, or set QUATANIM_TEST_ASSETS")
    from importlib.metadata import version

    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical CPUs, load average {load}); Python "
          f"{platform.python_version()}, numpy {np.__version__}, bvhio {version('bvhio')}, bvh {version('bvh')}; "
          f"{args.repeat} interleaved rounds; times in ms: median [min-max]")
    totals: dict[str, list[float]] = {}
    print(f"{'clip':28s} {'reader':16s} {'wall ms':>25s} {'cpu ms':>25s} {'MB/s':>6s} {'frames/s':>8s} "
          f"{'x wall':>7s} {'x cpu':>6s}")
    for path in clips:
        names = check(path)
        frames = quatanim_read(str(path))[0]
        megabytes = path.stat().st_size / 1e6
        results = measure(path, names, args.repeat)
        ours_wall, ours_cpu = (statistics.median(v) for v in results["quatanim read"])
        for name, (walls, cpus) in results.items():
            wall, cpu = statistics.median(walls), statistics.median(cpus)
            ratios = "" if name == "quatanim read" else f"{wall / ours_wall:6.1f}x {cpu / ours_cpu:5.1f}x"
            print(f"{path.name:28s} {name:16s} {spread(walls):>25s} {spread(cpus):>25s} {megabytes / wall:6.1f} "
                  f"{frames / wall:8.0f} {ratios:>14s}")
            totals.setdefault(name, [0.0, 0.0, 0.0, 0.0])
            totals[name][0] += wall
            totals[name][1] += cpu
            totals[name][2] += megabytes
            totals[name][3] += frames
    print()
    ours_wall, ours_cpu = totals["quatanim read"][:2]
    for name, (wall, cpu, megabytes, frames) in totals.items():
        ratio = "" if name == "quatanim read" else (
            f" -> quatanim {wall / ours_wall:.1f}x faster (wall), {cpu / ours_cpu:.1f}x (CPU)")
        print(f"all clips  {name:24s} {megabytes / wall:8.1f} MB/s {frames / wall:10.0f} frames/s{ratio}")
    measure_numbers(clips, args.repeat)


if __name__ == "__main__":
    main()
