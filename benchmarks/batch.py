"""Batch throughput: files per second for --jobs 2, a 2-worker Dask LocalCluster, and a shell loop.

    pip install ".[bench,distributed]"
    python benchmarks/batch.py [--files 1000] [--repeat 5] [--loop-files 40] [--tuned-cluster] [--baseline DIR]

The workload is issue 19's: FILES small JSON inputs of 10 tracks x 100 keys, resampled
on the default grid. The shell loop (one `quatanim resample` process per file, as a
farm task or a Makefile would run it) is timed on the first LOOP_FILES files; its rate
per file does not depend on how many files there are. Contenders are interleaved,
REPEAT rounds; medians and ranges are reported, with CPU time beside wall time.
Every round checks that the loop's outputs are the same bytes as --jobs 2's.

With --baseline DIR, --jobs 2 also runs with the quatanim package found in DIR (for
example ``git archive <commit> quatanim | tar -x -C DIR``), interleaved with the
others: a before/after in the same run, on the same load. Its outputs must be the
same bytes too.

The Dask cluster is started once, outside the timings, as a studio's cluster would
already be running: a scheduler and two worker processes (each under its nanny) with
one thread each and no dashboard, what ``dask scheduler`` and ``dask worker
--nworkers 2 --nthreads 1`` start on this machine. Its scheduler and nannies run in this
process, on the same cores. For the cluster, "cpu_s" is the command's own (the client)
and "all_cpu_s" adds the scheduler's and the workers' CPU time in the same round,
so that CPU per file compares with ``--jobs 2``, whose workers are the command's
children.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from _common import cpu_model


def make_inputs(folder: str, count: int) -> list[str]:
    rng = np.random.default_rng(19)
    paths = []
    for index in range(count):
        tracks = []
        for k in range(10):
            q = rng.normal(size=(100, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            tracks.append({"name": f"joint{k}", "times": [float(t) for t in range(100)],
                           "rotations": q.tolist(), "translations": rng.normal(size=(100, 3)).tolist()})
        path = os.path.join(folder, f"shot{index:04d}.json")
        with open(path, "w") as handle:
            json.dump({"tracks": tracks}, handle)
        paths.append(path)
    return paths


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def own_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def workers_cpu(cluster) -> float:
    """CPU seconds of the cluster's worker processes so far (live children: getrusage cannot see them)."""
    import psutil

    total = 0.0
    for child in psutil.Process().children(recursive=True):
        if child.pid in cluster_worker_pids(cluster):
            times = child.cpu_times()
            total += times.user + times.system
    return total


def cluster_worker_pids(cluster) -> set[int]:
    return {nanny.process.process.pid for nanny in cluster.workers.values()}


def timed(command: list[str] | None = None, script: str | None = None, cluster=None,
          env: dict[str, str] | None = None, cwd: str | None = None) -> tuple[float, float, float]:
    """Wall seconds, the command's CPU seconds and, with a `cluster`, the CPU seconds of the cluster as well."""
    cpu0, own0, wall0 = children_cpu(), own_cpu(), time.perf_counter()
    workers0 = workers_cpu(cluster) if cluster is not None else 0.0
    if script is not None:
        subprocess.run(["bash", "-c", script], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    else:
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=cwd)
    wall, cpu = time.perf_counter() - wall0, children_cpu() - cpu0
    if cluster is None:
        return wall, cpu, cpu
    return wall, cpu, cpu + (own_cpu() - own0) + (workers_cpu(cluster) - workers0)


def summary(name: str, files: int, runs: list[tuple[float, float, float]]) -> dict:
    rates = [files / wall for wall, _, _ in runs]
    total_cpu = statistics.median(t for _, _, t in runs)
    return {"name": name, "files": files, "files_per_s_median": statistics.median(rates),
            "files_per_s_range": [min(rates), max(rates)],
            "wall_s_median": statistics.median(w for w, _, _ in runs),
            "wall_s_range": [min(w for w, _, _ in runs), max(w for w, _, _ in runs)],
            "cpu_s_median": statistics.median(c for _, c, _ in runs),
            "all_cpu_s_median": total_cpu,
            "cpu_ms_per_file": 1e3 * total_cpu / files}


#: The --tuned-cluster row: the same cluster with the workers' statistical profiler off (it samples every
#: thread's stack every 10 ms, for the dashboard's profile page, which a farm cluster without a dashboard
#: never shows).
TUNED = {"distributed.worker.profile.enabled": False}


def start_cluster(config: dict | None = None):
    """A scheduler (in this process) and 2 worker processes with 1 thread each, no dashboard; None without Dask."""
    try:
        import dask
        from distributed import LocalCluster
    except ImportError:
        print("distributed is not installed: skipping the cluster", file=sys.stderr)
        return None
    with dask.config.set(config or {}):  # the nannies hand this configuration to their workers
        return LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=50)


def same_outputs(first: str, second: str, subset: bool = False) -> None:
    """Refuse to time contenders whose outputs differ (with `subset`, `first` holds some of `second`'s files)."""
    names = sorted(os.listdir(first))
    if not (set(names) <= set(os.listdir(second)) if subset else names == sorted(os.listdir(second))):
        raise SystemExit(f"{first} and {second} hold different files")
    for name in names:
        with open(os.path.join(first, name), "rb") as a, open(os.path.join(second, name), "rb") as b:
            if a.read() != b.read():
                raise SystemExit(f"{name}: the outputs differ between {first} and {second}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--files", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--loop-files", type=int, default=40)
    parser.add_argument("--no-cluster", action="store_true", help="skip the Dask LocalCluster contenders")
    parser.add_argument("--tuned-cluster", action="store_true",
                        help="also time a second cluster whose workers run without the statistical profiler")
    parser.add_argument("--baseline", metavar="DIR",
                        help="also time --jobs 2 with the quatanim package in DIR (another version: a before/after "
                             "in the same run), checking that its outputs are the same bytes")
    args = parser.parse_args()
    quatanim = [sys.executable, "-m", "quatanim"]
    root = tempfile.mkdtemp(prefix="quatanim-batch-")
    clusters = {}
    try:
        os.makedirs(os.path.join(root, "in"))
        os.makedirs(os.path.join(root, "loop"))
        inputs = make_inputs(os.path.join(root, "in"), args.files)
        loop_inputs = inputs[: args.loop_files]
        loop_script = " ; ".join(
            f"{' '.join(quatanim)} resample {p} -o {os.path.join(root, 'loop', os.path.basename(p))}"
            for p in loop_inputs)
        configs = {"2-worker LocalCluster": None, "2-worker LocalCluster, profiler off": TUNED}
        for name, config in list(configs.items())[: 0 if args.no_cluster else 2 if args.tuned_cluster else 1]:
            cluster = start_cluster(config)
            if cluster is not None:
                clusters[name] = cluster
        runs: dict[str, list[tuple[float, float, float]]] = {"shell loop": [], "--jobs 2": []}
        baseline = f"--jobs 2, baseline {args.baseline}"
        if args.baseline:
            runs[baseline] = []
        runs.update((name, []) for name in clusters)
        jobs = [*quatanim, "resample", *inputs, "--jobs", "2", "--quiet", "--output-dir"]
        load_before = os.getloadavg()
        for _ in range(args.repeat):
            runs["shell loop"].append(timed(script=loop_script))
            runs["--jobs 2"].append(timed([*jobs, os.path.join(root, "j")]))
            same_outputs(os.path.join(root, "loop"), os.path.join(root, "j"), subset=True)
            if args.baseline:
                # `python -m` puts the working folder first on sys.path: run there, not here.
                folder = os.path.abspath(args.baseline)
                env = {**os.environ, "PYTHONPATH": folder}
                runs[baseline].append(timed([*jobs, os.path.join(root, "b")], env=env, cwd=folder))
                same_outputs(os.path.join(root, "j"), os.path.join(root, "b"))
            for number, (name, cluster) in enumerate(clusters.items()):
                out = os.path.join(root, f"d{number}")
                runs[name].append(timed([*quatanim, "resample", *inputs, "--output-dir", out,
                                         "--scheduler", cluster.scheduler_address, "--quiet"], cluster=cluster))
                same_outputs(os.path.join(root, "j"), out)
        results = [summary(name, len(loop_inputs) if name == "shell loop" else len(inputs), rounds)
                   for name, rounds in runs.items()]
        loop_rate = results[0]["files_per_s_median"]
        jobs_rate = results[1]["files_per_s_median"]
        for result in results:
            result["vs_shell_loop"] = result["files_per_s_median"] / loop_rate
            result["vs_jobs2"] = result["files_per_s_median"] / jobs_rate
        if args.baseline:
            # Round by round (the same load on both): this version's rate and CPU against the baseline's.
            rounds = list(zip(runs["--jobs 2"], runs[baseline], strict=True))
            speed = [before[0] / after[0] for after, before in rounds]
            cpu = [after[2] / before[2] for after, before in rounds]
            results[1]["vs_baseline_rate_by_round"] = {"median": statistics.median(speed),
                                                       "range": [min(speed), max(speed)]}
            results[1]["vs_baseline_cpu_by_round"] = {"median": statistics.median(cpu), "range": [min(cpu), max(cpu)]}
        print(json.dumps({"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
                          "repeat": args.repeat, "load_average_before": load_before,
                          "load_average_after": os.getloadavg(), "results": results}, indent=2))
    finally:
        for cluster in clusters.values():
            cluster.close()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
