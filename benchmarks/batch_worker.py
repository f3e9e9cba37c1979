"""CPU per input in a warm batch worker, by phase: what `--jobs` pays per file once start-up is paid.

    python benchmarks/batch_worker.py [--files 1000] [--repeat 5] [--profile FILE]

The workload is benchmarks/batch.py's (issue 19): FILES small JSON inputs of 10 tracks x
100 keys, resampled on the default grid. Every input is run through the same steps as
:func:`quatanim.pipeline.resample_file`, in this one process (imports and caches warm, as
in a pool worker), inside the worker's own commit set-up (background fsync and rename,
the folder synced once). Each phase is timed in CPU time (``time.process_time``), summed
over the inputs; REPEAT rounds, medians and ranges. The commit threads' CPU falls into
whichever phase runs while they work, so "all" (the whole input) is the figure to
compare; the phases show where it goes.

With --profile, one more round runs under cProfile and its statistics (by internal time)
are written to FILE.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import shutil
import statistics
import sys
import tempfile
import time

from _common import cpu_model
from batch import make_inputs

from quatanim import io, pipeline
from quatanim.io.atomic import background_commits, deferred_directory_sync

PHASES = ("read", "grid", "resample", "write", "all")


def one_round(inputs: list[str], out: str, settings: pipeline.Settings) -> dict[str, float]:
    """CPU seconds per phase over all `inputs`, each one as a warm worker runs it."""
    totals = dict.fromkeys(PHASES, 0.0)
    clock = time.process_time
    with deferred_directory_sync(), background_commits(4) as commits:
        for path in inputs:
            target = os.path.join(out, os.path.basename(path))
            t0 = clock()
            fmt = settings.check_output(target, (path,))
            animation = pipeline.select_tracks(io.load(path), settings.tracks, path)
            t1 = clock()
            grid = pipeline._grid(animation, path, settings, None, fmt)
            t2 = clock()
            result = pipeline._resampler(animation)(animation, times=grid, method=settings.method,
                                                    extrapolate=settings.extrapolate,
                                                    translation=settings.translation)
            t3 = clock()
            io.save(result, target, settings.output_format)
            for commit in commits.take():
                commit.result()
            t4 = clock()
            for name, spent in zip(PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0), strict=True):
                totals[name] += spent
    return totals


def whole_round(inputs: list[str], out: str, settings: pipeline.Settings) -> float:
    """CPU seconds of :func:`quatanim.pipeline.resample_file` itself over all `inputs` (the check on the phases)."""
    start = time.process_time()
    with deferred_directory_sync(), background_commits(4) as commits:
        for path in inputs:
            pipeline.resample_file(path, os.path.join(out, os.path.basename(path)), settings)
            for commit in commits.take():
                commit.result()
    return time.process_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--files", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--profile", help="write cProfile statistics of one more round to this file")
    args = parser.parse_args()
    settings = pipeline.Settings()
    root = tempfile.mkdtemp(prefix="quatanim-worker-")
    try:
        os.makedirs(os.path.join(root, "in"))
        os.makedirs(os.path.join(root, "out"))
        inputs = make_inputs(os.path.join(root, "in"), args.files)
        out = os.path.join(root, "out")
        one_round(inputs[:50], out, settings)  # warm: imports, caches
        rounds = []
        whole = []
        for _ in range(args.repeat):
            rounds.append(one_round(inputs, out, settings))
            whole.append(whole_round(inputs, out, settings))
        if args.profile:
            profiler = cProfile.Profile()
            profiler.enable()
            one_round(inputs, out, settings)
            profiler.disable()
            with open(args.profile, "w") as handle:
                pstats.Stats(profiler, stream=handle).sort_stats("tottime").print_stats(60)
        per_file = {name: [1e3 * r[name] / len(inputs) for r in rounds] for name in PHASES}
        whole_ms = [1e3 * w / len(inputs) for w in whole]
        print(json.dumps({
            "cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            "files": len(inputs), "repeat": args.repeat, "load_average_after": os.getloadavg(),
            "cpu_ms_per_file_median": {name: round(statistics.median(v), 3) for name, v in per_file.items()},
            "cpu_ms_per_file_range": {name: [round(min(v), 3), round(max(v), 3)] for name, v in per_file.items()},
            "resample_file_cpu_ms_per_file_median": round(statistics.median(whole_ms), 3),
            "resample_file_cpu_ms_per_file_range": [round(min(whole_ms), 3), round(max(whole_ms), 3)],
        }, indent=2))
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
