"""Batch throughput: files per second for --jobs 2, a 2-worker Dask cluster, and a shell loop.

    pip install ".[bench,distributed]"
    python benchmarks/batch.py [--files 1000] [--repeat 5] [--loop-files 40] [--tuned-cluster]
        [--cluster local|command|both] [--no-stealing-cluster] [--baseline DIR]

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
one thread each and no dashboard. ``--cluster local`` (the default) is a LocalCluster,
whose scheduler and nannies run in this process, on the same cores; ``--cluster command``
is what a user starts by hand, ``dask scheduler`` and two ``dask worker --nworkers 1
--nthreads 1``, each a process of its own. ``--tuned-cluster`` adds the same cluster with
the workers' statistical profiler off, ``--no-stealing-cluster`` one without work
stealing; each variant is named as such in the output. For a cluster, "cpu_s" is the
command's own (the client) and "all_cpu_s" adds the scheduler's, the nannies' and the
workers' CPU time in the same round ("cpu_ms_per_file_by_process" splits it), so that
CPU per file compares with ``--jobs 2``, whose workers are the command's children.

The floor: on each cluster, in the same rounds, ``_dask_floor.py`` submits the same
inputs through quatanim's own ``run_dask`` (one task per input, the same graph, the same
gathers) with a job that returns at once ("no-op tasks") and one that burns the CPU time
one input's work takes in a warm process ("tasks spinning"; "work_per_input_cpu_ms",
measured before the rounds). The spinning floor is the best rate any client can reach
with one task per input on that cluster; "quatanim_rate_over_floor_rate" is the fraction
of it that quatanim reaches.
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


#: The floor of one task per input (see that script).
FLOOR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_dask_floor.py")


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
    if isinstance(cluster, CommandCluster):
        return cluster.worker_pids()
    return {nanny.process.process.pid for nanny in cluster.workers.values()}


def services_cpu(cluster) -> float:
    """CPU seconds so far of the scheduler and the nannies: this process for a LocalCluster (they run in it)."""
    if not isinstance(cluster, CommandCluster):
        return own_cpu()
    return sum(sum(process.cpu_times()[:2]) for process in cluster.services())


class CommandCluster:
    """What a user starts by hand: ``dask scheduler`` and two ``dask worker --nworkers 1 --nthreads 1``, each
    worker process under its nanny, every one a process of its own, no dashboard.

    `env` is added to their environment (``DASK_...`` variables configure them as a user would).
    """

    def __init__(self, env: dict[str, str] | None = None):
        import psutil

        folder = tempfile.mkdtemp(prefix="quatanim-cluster-")
        self._folder, file = folder, os.path.join(folder, "scheduler.json")
        here = os.path.dirname(os.path.abspath(__file__))  # the floor's jobs (_dask_floor) are imported from here
        environ = dict(os.environ, **(env or {}))
        environ["PYTHONPATH"] = os.pathsep.join(filter(None, [environ.get("PYTHONPATH"), here]))
        dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": environ}
        self._processes = [subprocess.Popen([*dask, "--no-dashboard", "--port", "0", "--scheduler-file", file],
                                            **quiet)]
        try:  # a cluster that fails to start leaves no process behind
            self.scheduler_address = self._address(file)
            worker = [sys.executable, "-m", "distributed.cli.dask_worker", self.scheduler_address, "--nworkers",
                      "1", "--nthreads", "1", "--no-dashboard"]
            self._processes += [subprocess.Popen(worker, **quiet) for _ in range(2)]
            from distributed import Client

            with Client(self.scheduler_address, set_as_default=False) as client:
                client.wait_for_workers(2, timeout=120)
        except BaseException:
            self.close()
            raise
        self._psutil = [psutil.Process(process.pid) for process in self._processes]

    @staticmethod
    def _address(file: str) -> str:
        """The address the scheduler writes into `file` once it listens (the file may be half-written)."""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with open(file) as handle:
                    return json.load(handle)["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.05)
        raise SystemExit("the dask scheduler did not start within 60 s")

    def worker_pids(self) -> set[int]:
        return {child.pid for nanny in self._psutil[1:] for child in nanny.children()}

    def services(self) -> list:
        return self._psutil

    def close(self) -> None:
        for process in reversed(self._processes):
            process.terminate()
        for process in self._processes:
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
        shutil.rmtree(self._folder, ignore_errors=True)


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


def timed_on_cluster(command: list[str], cluster) -> tuple[float, float, float, dict[str, float]]:
    """As :func:`timed` with a `cluster`, and the CPU seconds of each part: the command (the client), this
    process (the scheduler and the nannies) and the worker processes."""
    cpu0, own0, workers0, wall0 = children_cpu(), services_cpu(cluster), workers_cpu(cluster), time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - wall0
    parts = {"client": children_cpu() - cpu0, "scheduler_and_nannies": services_cpu(cluster) - own0,
             "workers": workers_cpu(cluster) - workers0}
    return wall, parts["client"], sum(parts.values()), parts


def work_per_input(inputs: list[str], folder: str) -> float:
    """The median CPU seconds of one input's work in a warm process (read, resample, write): what a floor
    task spins for."""
    from quatanim import pipeline

    settings = pipeline.Settings()
    times = []
    for index, path in enumerate(inputs):
        began = time.thread_time()
        pipeline.resample_file(path, os.path.join(folder, os.path.basename(path)), settings)
        if index >= min(20, len(inputs) // 2):  # the first ones pay for imports and caches
            times.append(time.thread_time() - began)
    return statistics.median(times)


def cluster_summary(name: str, files: int, runs: list[tuple[float, float, float, dict[str, float]]]) -> dict:
    """:func:`summary`, with the CPU per file of each part of the cluster."""
    result = summary(name, files, [run[:3] for run in runs])
    result["cpu_ms_per_file_by_process"] = {
        part: 1e3 * statistics.median(run[3][part] for run in runs) / files for part in runs[0][3]}
    return result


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


#: The same settings as a user sets them on the command line's processes.
TUNED_ENV = {"DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"}
#: A documented variant, never the default: the scheduler does not move queued tasks between workers.
NO_STEALING_ENV = {"DASK_DISTRIBUTED__SCHEDULER__WORK_STEALING": "False"}


def start_cluster(config: dict | None = None, kind: str = "local", env: dict[str, str] | None = None):
    """A scheduler and 2 worker processes with 1 thread each, no dashboard; None without Dask.

    `kind` "local" is a LocalCluster, whose scheduler and nannies run in this process (with `config`);
    "command" is :class:`CommandCluster` (with `env`).
    """
    try:
        import dask
        from distributed import LocalCluster
    except ImportError:
        print("distributed is not installed: skipping the cluster", file=sys.stderr)
        return None
    if kind == "command":
        return CommandCluster(env)
    with dask.config.set(config or {}):  # the nannies hand this configuration to their workers
        return LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=50)


def start_clusters(args: argparse.Namespace, clusters: dict) -> None:
    """Into `clusters`, by name, the clusters the command line asks for: the default one of each kind, and
    the variants (each one named as such, never as the default)."""
    for kind in [] if args.no_cluster else ["local", "command"] if args.cluster == "both" else [args.cluster]:
        label = "2-worker LocalCluster" if kind == "local" else "dask scheduler + 2 dask worker"
        variants = {label: ({}, {})}
        if args.tuned_cluster:
            variants[f"{label}, profiler off"] = (TUNED, TUNED_ENV)
        if args.no_stealing_cluster:
            variants[f"{label}, work stealing off"] = ({"distributed.scheduler.work-stealing": False},
                                                       NO_STEALING_ENV)
        for name, (config, env) in variants.items():
            cluster = start_cluster(config, kind, env)
            if cluster is not None:
                clusters[name] = cluster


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
    parser.add_argument("--cluster", choices=["local", "command", "both"], default="local",
                        help="a LocalCluster (scheduler and nannies in this process; the default, as issue 19 "
                             "says), what `dask scheduler` and `dask worker` start (each a process), or both")
    parser.add_argument("--no-stealing-cluster", action="store_true",
                        help="also time a cluster whose scheduler does not steal work (a documented variant)")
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
        start_clusters(args, clusters)
        runs: dict[str, list[tuple[float, float, float]]] = {"shell loop": [], "--jobs 2": []}
        baseline = f"--jobs 2, baseline {args.baseline}"
        if args.baseline:
            runs[baseline] = []
        jobs = [*quatanim, "resample", *inputs, "--jobs", "2", "--quiet", "--output-dir"]
        work = work_per_input(inputs[:200], os.path.join(root, "loop")) if clusters else 0.0
        floors = {"floor, no-op tasks": "noop", f"floor, tasks spinning {1e3 * work:.2f} ms": "spin"}
        cluster_runs: dict[str, list[tuple[float, float, float, dict[str, float]]]] = {
            f"{name}{suffix}": [] for name in clusters for suffix in ["", *(f": {floor}" for floor in floors)]}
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
                cluster_runs[name].append(timed_on_cluster(
                    [*quatanim, "resample", *inputs, "--output-dir", out, "--scheduler", cluster.scheduler_address,
                     "--quiet"], cluster))
                same_outputs(os.path.join(root, "j"), out)
                for floor, job in floors.items():  # quatanim's client and tasks, with jobs that write nothing
                    cluster_runs[f"{name}: {floor}"].append(timed_on_cluster(
                        [sys.executable, FLOOR, cluster.scheduler_address, job, repr(work), *inputs,
                         "--output-dir", out], cluster))
        results = [summary(name, len(loop_inputs) if name == "shell loop" else len(inputs), rounds)
                   for name, rounds in runs.items()]
        results += [cluster_summary(name, len(inputs), rounds) for name, rounds in cluster_runs.items()]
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
        rate = {result["name"]: result["files_per_s_median"] for result in results}
        of_floor = {name: {floor: rate[name] / rate[f"{name}: {floor}"] for floor in floors} for name in clusters}
        print(json.dumps({"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
                          "repeat": args.repeat, "work_per_input_cpu_ms": 1e3 * work,
                          "quatanim_rate_over_floor_rate": of_floor, "load_average_before": load_before,
                          "load_average_after": os.getloadavg(), "results": results}, indent=2))
    finally:
        for cluster in clusters.values():
            cluster.close()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
