"""Keyframe reduction side by side: quatanim reduce, glTF-Transform resample(), gltfpack.

Usage::

    PYTHONPATH=. python benchmarks/reduce.py [--assets /work/shared/assets] [--runs 5]
    PYTHONPATH=. python benchmarks/reduce.py --squad-only [--squad-greedy]   # squad_recovery() alone
    PYTHONPATH=. python benchmarks/reduce.py --squad-speed [--baseline DIR]   # the command on every shared BVH clip
    PYTHONPATH=. python benchmarks/reduce.py --optimum-check   # slerp key counts against an independent optimum

For each CMU clip (parsed here, minimally: R = Rc1 Rc2 Rc3 intrinsic in the
channel order) the joint rotations are rounded to float32 (what a glTF file
holds) and given to every tool as the same data. For each glTF-Transform
tolerance (1e-4, 1e-3) the peer's *true* worst rotation error is measured at
every original key time (slerp between the keys it kept, as glTF LINEAR
specifies), and quatanim reduces with exactly that ``max_angle``. Key counts
are rotation keys; translations are left out of both, so that the counts
compare like with like. gltfpack (``-af 60``, the clips' own rate, ``-noq``) is
shown for its key count and true error.

npm packages are installed on first use into ~/.cache/quatanim-bench/reduce-node.
Timings are medians of interleaved runs, CPU time beside wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from quatanim import euler, keysearch, quat
from quatanim.interpolate import sample_rotations
from quatanim.keysearch import rotation_errors
from quatanim.model import Animation, Track
from quatanim.reduction import reduce_animation
from _common import cpu_model, interleaved

HERE = Path(__file__).resolve().parent
NODE_DIR = Path.home() / ".cache" / "quatanim-bench" / "reduce-node"
PACKAGES = ("@gltf-transform/core@4.5.1", "@gltf-transform/functions@4.5.1", "gltfpack")
TOLERANCES = (1e-4, 1e-3)


def parse_bvh(path: Path) -> Animation:
    """Joint rotations of a BVH file, one track per joint with rotation channels (frames as time codes)."""
    tokens = path.read_text().split()
    joints: list[tuple[str, list[str]]] = []
    at = 0
    name = None
    while tokens[at] != "MOTION":
        word = tokens[at]
        if word in ("ROOT", "JOINT"):
            name = tokens[at + 1]
        elif word == "End":
            name = None
        elif word == "CHANNELS":
            count = int(tokens[at + 1])
            joints.append((name or f"end{at}", tokens[at + 2: at + 2 + count]))
            at += 1 + count
        at += 1
    frames = int(tokens[at + 2])
    frame_time = float(tokens[at + 5])
    width = sum(len(c) for _, c in joints)
    values = np.array(tokens[at + 6: at + 6 + frames * width], dtype=np.float64).reshape(frames, width)
    tracks, column = [], 0
    times = np.arange(frames, dtype=np.float64)
    for joint, channels in joints:
        rot = [c for c in channels if c.endswith("rotation")]
        cols = [column + channels.index(c) for c in rot]
        column += len(channels)
        if len(rot) == 3:
            seq = "".join(c[0].upper() for c in rot)
            tracks.append(Track(joint, times, euler.from_euler(values[:, cols], seq, degrees=True)))
    return Animation(tracks, 1.0 / frame_time)


def as_float32(animation: Animation) -> Animation:
    return animation.replace_tracks(
        Track(t.name, t.times, quat.make_continuous(t.rotations.astype(np.float32).astype(np.float64)))
        for t in animation.tracks)


# --- the peers ------------------------------------------------------------------------------------


def ensure_node() -> Path | None:
    if shutil.which("node") is None or shutil.which("npm") is None:
        print("node/npm not found: peers skipped", file=sys.stderr)
        return None
    if not (NODE_DIR / "node_modules" / "@gltf-transform" / "functions").exists():
        NODE_DIR.mkdir(parents=True, exist_ok=True)
        (NODE_DIR / "package.json").write_text('{"name": "quatanim-reduce-bench", "private": true}\n')
        subprocess.run(["npm", "install", "--no-audit", "--no-fund", *PACKAGES], cwd=NODE_DIR, check=True,
                       stdout=subprocess.DEVNULL)
    script = NODE_DIR / "reduce_peer.mjs"
    shutil.copyfile(HERE / "reduce_peer.mjs", script)
    return script


def peer_job(script: Path, job: dict) -> dict:
    done = subprocess.run(["node", str(script)], input=json.dumps(job).encode(), capture_output=True, check=True,
                          cwd=NODE_DIR)
    return json.loads(done.stdout)


def gltf_tracks(animation: Animation) -> list[dict]:
    seconds = 1.0 / animation.time_codes_per_second
    return [{"name": t.name, "times": (t.times * seconds).tolist(),
             "rotations": t.rotations[:, [1, 2, 3, 0]].ravel().tolist()} for t in animation.tracks]


def peer_errors(animation: Animation, channels: list[dict]) -> tuple[int, float]:
    """Rotation keys kept and the true worst angle (slerp of the kept keys) at every original key time."""
    by_name = {c["name"]: c for c in channels if c["path"] == "rotation"}
    seconds = 1.0 / animation.time_codes_per_second
    keys, worst = 0, 0.0
    for track in animation.tracks:
        channel = by_name.get(track.name)
        if channel is None:  # dropped as constant: the node's rest rotation stands (identity here)
            got = np.tile([1.0, 0, 0, 0], (len(track), 1))
        else:
            values = np.asarray(channel["values"], dtype=np.float64).reshape(-1, 4)[:, [3, 0, 1, 2]]
            values /= np.linalg.norm(values, axis=1, keepdims=True)
            kt = np.asarray(channel["times"], dtype=np.float64) / seconds
            keys += len(kt)
            got = sample_rotations(kt, values, track.times) if len(kt) > 1 else np.repeat(values, len(track), 0)
        worst = max(worst, float(rotation_errors(got, track.rotations).max()))
    return keys, worst


def run_gltfpack(script: Path, animation: Animation) -> tuple[int, float] | None:
    exe = NODE_DIR / "node_modules" / ".bin" / "gltfpack"
    if not exe.exists():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "in.gltf"), os.path.join(tmp, "out.gltf")
        peer_job(script, {"mode": "write", "path": src, "tracks": gltf_tracks(animation)})
        subprocess.run([str(exe), "-i", src, "-o", dst, "-af", str(round(animation.time_codes_per_second)), "-noq"],
                       check=True, capture_output=True)
        return peer_errors(animation, peer_job(script, {"mode": "read", "path": dst})["channels"])


# --- quatanim -------------------------------------------------------------------------------------


def timed(fn, runs: int) -> tuple[float, float, object]:
    walls, cpus, result = [], [], None
    for _ in range(runs):
        w, c = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus), result


def exhaustive(animation: Animation, max_angle: float):
    """The proven optimum: every span searched exhaustively (the clips are short enough)."""
    saved = keysearch.EXHAUSTIVE_SPAN
    keysearch.EXHAUSTIVE_SPAN = max(len(t) for t in animation.tracks) + 1
    try:
        return reduce_animation(animation, max_angle=max_angle)
    finally:
        keysearch.EXHAUSTIVE_SPAN = saved


def gltf_animation(script: Path, path: Path) -> Animation | None:
    """The LINEAR rotation channels of a glTF asset (read by glTF-Transform), times in seconds."""
    tracks = []
    for number, channel in enumerate(peer_job(script, {"mode": "read", "path": str(path)})["channels"]):
        if channel["path"] != "rotation" or channel["interpolation"] != "LINEAR" or len(channel["times"]) < 3:
            continue
        values = np.asarray(channel["values"], dtype=np.float64).reshape(-1, 4)
        if channel["normalized"]:
            continue  # quantized outputs: left out rather than decoded here
        tracks.append(Track(f"{channel['name']}#{number}", np.asarray(channel["times"], dtype=np.float64),
                            quat.make_continuous(values[:, [3, 0, 1, 2]])))
    return Animation(tracks, 1.0) if tracks else None


def compare_clip(path: Path, script: Path | None, runs: int, animation: Animation | None = None) -> list[dict]:
    animation = as_float32(parse_bvh(path)) if animation is None else animation
    keys_in = sum(len(t) for t in animation.tracks)
    rows = []
    for tolerance in TOLERANCES:
        if script is None:
            break
        peer_walls = []
        for _ in range(runs):
            result = peer_job(script, {"mode": "resample", "tolerance": tolerance, "tracks": gltf_tracks(animation)})
            peer_walls.append(result["seconds"])
        peer_keys, peer_true = peer_errors(animation, result["channels"])
        wall, cpu, reduction = timed(lambda a=peer_true: reduce_animation(animation, max_angle=a), runs)
        optimum = exhaustive(animation, peer_true)
        rows.append({
            "clip": path.name, "tolerance": tolerance, "keys_in": keys_in, "peer_keys": peer_keys,
            "peer_true_deg": math.degrees(peer_true), "overshoot_vs_2tol": peer_true / (2 * tolerance),
            "quatanim_keys": reduction.keys_out, "ratio_to_peer": reduction.keys_out / peer_keys,
            "quatanim_true_deg": math.degrees(max(t.max_angle for t in reduction.tracks)),
            "proven_minimal": all(t.minimal for t in reduction.tracks),
            "optimal_keys": optimum.keys_out, "optimum_proven": all(t.minimal for t in optimum.tracks),
            "over_optimal_pct": 100 * (reduction.keys_out / optimum.keys_out - 1),
            "quatanim_wall_ms": wall * 1e3, "quatanim_cpu_ms": cpu * 1e3,
            "peer_ms": statistics.median(peer_walls) * 1e3,
        })
    if script is not None:
        packed = run_gltfpack(script, animation)
        if packed is not None:
            rows.append({"clip": path.name, "gltfpack_keys": packed[0], "gltfpack_true_deg": math.degrees(packed[1]),
                         "keys_in": keys_in})
    return rows


SQUAD_LAYOUTS = (("even, every 20 frames", 20, 20, 7), ("uneven, 12-30 frames", 12, 30, 7),
                 ("uneven, 8-40 frames", 8, 40, 1), ("uneven, 8-40 frames", 8, 40, 2),
                 ("uneven, 8-40 frames", 8, 40, 3))


def squad_layout(low: int, high: int, seed: int, bake: str, tracks: int = 5, count: int = 12) -> Animation:
    """`tracks` tracks of `count` sparse keys `low`-`high` frames apart, baked at every frame by `bake`.

    Rotations turn 0.2-0.8 rad about a random axis per key; translations are a random walk per key,
    baked linearly (what ``reduce`` interpolates them by).
    """
    rng = np.random.default_rng(seed)
    baked = []
    for number in range(tracks):
        gaps = np.full(count - 1, float(low)) if low == high else np.round(rng.uniform(low, high, count - 1))
        times = np.concatenate([[0.0], np.cumsum(gaps)])
        axis = rng.normal(size=(count, 3))
        steps = quat.from_axis_angle(axis / np.linalg.norm(axis, axis=1, keepdims=True),
                                     rng.uniform(0.2, 0.8, count))
        sparse = Track(f"j{number}", times, _chain(steps), np.cumsum(rng.normal(size=(count, 3)), axis=0))
        baked.append(sparse.sample(np.arange(0, times[-1] + 1), method=bake))
    return Animation(baked, 60.0)


def _rounds(contenders: dict, runs: int) -> dict:
    """Per contender: medians and [min, max] of CPU and wall seconds over `runs` interleaved rounds, and its result."""
    walls: dict[str, list[float]] = {name: [] for name in contenders}
    cpus: dict[str, list[float]] = {name: [] for name in contenders}
    results: dict = {}
    for _ in range(runs):
        wall, cpu, results = interleaved(contenders, 1)
        for name in contenders:
            walls[name].append(wall[name])
            cpus[name].append(cpu[name])
    return {name: {"cpu_s": statistics.median(cpus[name]), "cpu_range": [min(cpus[name]), max(cpus[name])],
                   "wall_s": statistics.median(walls[name]), "wall_range": [min(walls[name]), max(walls[name])],
                   "result": results[name]} for name in contenders}


def squad_recovery(runs: int, clips: list[Path] = (), greedy: bool = False) -> list[dict]:
    """Sparse smooth keys baked at 60 fps by squad or spline, reduced back at 0.01 degrees (squad and slerp).

    One row per layout and bake: the sparse key count, what each method keeps and
    its ratio to the sparse keys, CPU and wall time (median and range of `runs`
    interleaved rounds). `greedy` adds the earlier verified greedy squad search
    (slow: one round). Then the same for each CMU clip's rotations.
    """
    from quatanim import squadsearch

    rows = []
    cases = [(f"{name}, seed {seed}", squad_layout(low, high, seed, bake), bake)
             for name, low, high, seed in SQUAD_LAYOUTS for bake in ("squad", "spline")]
    cases += [(path.name, Animation([Track(t.name, t.times, t.rotations) for t in parse_bvh(path).tracks], 60.0),
               "mocap") for path in clips]
    for label, animation, bake in cases:
        contenders = {method: (lambda m=method, a=animation: reduce_animation(a, method=m).keys_out)
                      for method in ("squad", "slerp")}
        row = {"layout": label, "baked_by": bake, "keys_in": sum(len(t) for t in animation.tracks)}
        if bake != "mocap":
            row["sparse_keys"] = 12 * len(animation.tracks)
        for name, measured in _rounds(contenders, runs).items():
            row[f"{name}_keys"] = measured.pop("result")
            row.update({f"{name}_{field}": value for field, value in measured.items()})
            if "sparse_keys" in row:
                row[f"{name}_ratio_to_sparse"] = row[f"{name}_keys"] / row["sparse_keys"]
        row["squad_cpu_over_slerp_cpu"] = row["squad_cpu_s"] / row["slerp_cpu_s"]
        if greedy:
            batches = [keysearch.Batch.of([(np.asarray(t.times), t.rotations, t.translations, t.scales)])
                       for t in animation.tracks if len(t) > 2]
            bounds = keysearch.Bounds(math.radians(0.01), 1e-4, 1e-4)
            start = time.process_time()
            row["greedy_search_keys"] = sum(squadsearch.greedy(b, bounds).size for b in batches)
            row["greedy_search_cpu_s"] = time.process_time() - start
        rows.append(row)
    return rows


def _chain(steps: np.ndarray) -> np.ndarray:
    keys = [quat.identity()]
    for step in steps[1:]:
        keys.append(quat.multiply(keys[-1], step))
    return np.asarray(keys)


def cubic_vs_slerp(clips: list[Path], runs: int) -> list[dict]:
    """Rotation keys kept by ``cubicspline`` (glTF CUBICSPLINE) and by ``slerp`` at the same bound.

    On smooth curves (12 sparse keys per track, baked at 60 fps by squad and by the C2
    spline; translations by the C1 Hermite; and the rotations alone) and on the CMU clips (float32 rotations, as
    for the peers). A CUBICSPLINE key stores three values (in-tangent, value, out-tangent),
    so ``cubic_floats_ratio`` compares the samplers' output sizes too. Times are medians
    (and ranges) of `runs` interleaved runs, CPU beside wall.
    """
    rng = np.random.default_rng(11)
    cases: list[tuple[str, Animation, int]] = []
    for method in ("squad", "spline"):
        tracks = []
        for number in range(5):
            times = np.arange(12) * 20.0
            axis = rng.normal(size=(12, 3))
            steps = quat.from_axis_angle(axis / np.linalg.norm(axis, axis=1, keepdims=True), rng.uniform(0.2, 0.8, 12))
            sparse = Track(f"j{number}", times, _chain(steps), np.cumsum(rng.normal(size=(12, 3)), axis=0))
            tracks.append(sparse.sample(np.arange(times[-1] + 1), method=method, translation="cubic"))
        cases.append((f"baked by {method} (5 tracks x 12 keys)", Animation(tracks, 60.0), 5 * 12))
        # Rotations alone: the Hermite translations above bind slerp's linear ones.
        cases.append((f"baked by {method}, rotations only", Animation(
            [Track(t.name, t.times, t.rotations) for t in tracks], 60.0), 5 * 12))
    cases += [(path.name, as_float32(parse_bvh(path)), 0) for path in clips]
    rows = []
    for name, animation, sparse_keys in cases:
        for degrees in (0.01, 0.1, 1.0):
            contenders = {method: (lambda m=method, a=animation, d=degrees: reduce_animation(
                a, max_angle=math.radians(d), max_distance=1e-4, method=m)) for method in ("slerp", "cubicspline")}
            wall, cpu, results = interleaved_ranges(contenders, runs)
            slerp, cubic = results["slerp"], results["cubicspline"]
            rows.append({
                "case": name, "max_angle_deg": degrees, "keys_in": slerp.keys_in, "sparse_keys": sparse_keys or None,
                "slerp_keys": slerp.keys_out, "cubic_keys": cubic.keys_out,
                "cubic_over_slerp_keys": cubic.keys_out / slerp.keys_out,
                "cubic_floats_ratio": 3 * cubic.keys_out / slerp.keys_out,
                "cubic_worst_deg": math.degrees(max(t.max_angle for t in cubic.tracks)),
                **{f"{m}_{k}": v for m in contenders for k, v in (
                    ("cpu_s", cpu[m][0]), ("cpu_range_s", cpu[m][1]), ("wall_s", wall[m][0]),
                    ("wall_range_s", wall[m][1]))},
                "cubic_cpu_over_slerp": cpu["cubicspline"][0] / cpu["slerp"][0],
            })
    return rows


def interleaved_ranges(contenders: dict, runs: int) -> tuple[dict, dict, dict]:
    """(median, [min, max]) wall and CPU seconds per contender over `runs` interleaved rounds, and the results."""
    rounds = [interleaved(contenders, 1) for _ in range(runs)]

    def summary(which: int) -> dict:
        return {n: (statistics.median(v := [r[which][n] for r in rounds]), [min(v), max(v)]) for n in contenders}

    return summary(0), summary(1), rounds[-1][2]


def throughput(clips: list[Path], runs: int, script: Path | None = None, copies: int = 10) -> dict:
    """Slerp reduction speed at the default bound: every CMU track, repeated `copies` times as separate tracks.

    `runs` runs of quatanim, interleaved with glTF-Transform's resample() (its default tolerance
    1e-4) on the same tracks when node is available. quatanim's CPU and wall time per run (the
    reduction and its own check, not building the Animation); glTF-Transform's time is wall time of
    resample() alone, measured inside node (start-up and JSON transfer not counted). Medians and
    ranges; the speed ratio compares wall with wall, in the same run.
    """
    tracks = []
    for path in clips:
        parsed = parse_bvh(path)
        for copy in range(copies):
            for t in parsed.tracks:
                tracks.append(Track(f"{path.stem}/{copy}/{t.name}", t.times, t.rotations))
    animation = Animation(tracks, 60.0)
    keys = sum(len(t) for t in tracks)
    peer_job_input = {"mode": "resample", "tolerance": 1e-4, "tracks": gltf_tracks(animation) if script else []}
    walls, cpus, peer_walls = [], [], []
    reduction = reduce_animation(animation)  # warm-up: imports, first-touch of the arrays
    for _ in range(runs):
        wall, cpu = time.perf_counter(), time.process_time()
        reduction = reduce_animation(animation)
        cpus.append(time.process_time() - cpu)
        walls.append(time.perf_counter() - wall)
        if script is not None:
            peer_walls.append(peer_job(script, peer_job_input)["seconds"])
    row = {
        "cpu_model": cpu_model(), "load_average": os.getloadavg(), "runs": runs,
        "keys_in": keys, "keys_out": reduction.keys_out,
        "cpu_s": statistics.median(cpus), "cpu_s_range": [min(cpus), max(cpus)],
        "wall_s": statistics.median(walls), "wall_s_range": [min(walls), max(walls)],
        "mkeys_per_s_cpu": keys / statistics.median(cpus) / 1e6,
        "mkeys_per_s_wall": keys / statistics.median(walls) / 1e6,
    }
    if peer_walls:
        row.update({"gltf_transform_wall_s": statistics.median(peer_walls),
                    "gltf_transform_wall_s_range": [min(peer_walls), max(peer_walls)],
                    "gltf_transform_mkeys_per_s_wall": keys / statistics.median(peer_walls) / 1e6,
                    "speed_ratio_to_gltf_transform_wall": statistics.median(peer_walls) / statistics.median(walls)})
    return row


def command_round(command: list[str], root: str) -> tuple[float, float]:
    """Wall and CPU seconds (user + system of the child, from wait4) of one command, with quatanim from `root`.

    It runs in `root`: ``python -m`` puts the working folder first on the path.
    """
    env = {**os.environ, "PYTHONPATH": root}
    before, wall = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    subprocess.run(command, check=True, env=env, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall, after = time.perf_counter() - wall, resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def kept_keys(path: str) -> dict[str, list[float]]:
    """Per track of a file (quatanim reads it): its key times."""
    from quatanim import io

    return {track.name: track.times.tolist() for track in io.load(path).tracks}


def squad_speed(files: list[Path], runs: int, baseline: str | None) -> list[dict]:
    """`quatanim reduce IN -o OUT.json --method squad` (and ``slerp``) as commands: this tree against `baseline`.

    Each round runs every contender once, interleaved (this tree's squad, the
    baseline's squad, then the same for slerp), each a fresh process as a pipeline
    runs it: start-up, reading, the search, the check and the write. Per file and
    contender: median and [min, max] of CPU (user + system, wait4) and wall seconds
    over `runs` rounds, and the baseline's CPU over this tree's, round by round. The
    outputs are compared track by track: key counts (``more`` must be 0) and times.
    """
    trees = {"this": str(HERE.parent)}
    if baseline:
        trees["baseline"] = os.path.abspath(baseline)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for path in files:
            contenders = {}
            for method in ("squad", "slerp"):
                for tree, root in trees.items():
                    out = os.path.join(folder, f"{tree}-{method}.json")
                    contenders[(tree, method)] = ([sys.executable, "-m", "quatanim", "reduce", str(path.resolve()),
                                                   "-o", out, "--method", method, "-q"], root, out)
            times: dict = {name: [] for name in contenders}
            load = os.getloadavg()
            for _ in range(runs):
                for name, (command, root, _) in contenders.items():
                    times[name].append(command_round(command, root))
            row: dict = {"file": path.name, "cpu_model": cpu_model(), "runs": runs,
                         "load_average_before": load, "load_average_after": os.getloadavg()}
            for (tree, method), measured in times.items():
                walls, cpus = [w for w, _ in measured], [c for _, c in measured]
                kept = kept_keys(contenders[(tree, method)][2])
                row[f"{tree}_{method}"] = {
                    "cpu_s": statistics.median(cpus), "cpu_range": [min(cpus), max(cpus)],
                    "wall_s": statistics.median(walls), "wall_range": [min(walls), max(walls)],
                    "keys_out": sum(len(v) for v in kept.values())}
                if tree == "baseline":
                    this = kept_keys(contenders[("this", method)][2])
                    ratios = [b[1] / t[1] for b, t in zip(measured, times[("this", method)], strict=True)]
                    row[f"{method}_baseline_cpu_over_this"] = {"median": statistics.median(ratios),
                                                               "range": [min(ratios), max(ratios)]}
                    row[f"{method}_tracks"] = {
                        "same_times": sum(this[n] == kept[n] for n in kept),
                        "more": sum(len(this[n]) > len(kept[n]) for n in kept),
                        "fewer": sum(len(this[n]) < len(kept[n]) for n in kept), "of": len(kept)}
            row["keys_in"] = sum(len(v) for v in kept_keys(str(path)).values())
            rows.append(row)
            print(json.dumps({"squad_speed": row}), flush=True)
    return rows


def _angles(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angles between unit quaternions (..., 4), sign-insensitive: the chord form, exact near 0."""
    chord = np.minimum(np.linalg.norm(p - q, axis=-1), np.linalg.norm(p + q, axis=-1))
    return 4 * np.arcsin(np.clip(chord / 2, 0, 1))


def _slerp(p: np.ndarray, q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The shortest-arc slerp from `p` to `q` (..., 4) at `u` (...), from its textbook formula."""
    dot = np.sum(p * q, axis=-1)
    q = np.where(dot[..., None] < 0, -q, q)
    theta = np.arccos(np.clip(np.abs(dot), 0, 1))[..., None]
    u = u[..., None]
    small = theta < 1e-6
    with np.errstate(invalid="ignore", divide="ignore"):
        arc = (np.sin((1 - u) * theta) * p + np.sin(u * theta) * q) / np.sin(theta)
    line = (1 - u) * p + u * q
    out = np.where(small, line, arc)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def optimal_slerp_keys(times: np.ndarray, q: np.ndarray, bound: float) -> int:
    """The fewest keys of one track under ``slerp`` within `bound` at every key: an exhaustive dynamic programme.

    Independent of quatanim's search: every segment ``[i, j]`` is tested at every key it skips with the
    textbook slerp, up to the furthest ``j`` that the triangle inequality allows: the slerp is ``u θ_ij``
    from ``q_i``, so a valid segment's mean speed ``θ_ij / (t_j - t_i)`` lies in ``[(d_ik - bound) / (t_k - t_i),
    (d_ik + bound) / (t_k - t_i)]`` for every skipped ``k``, an interval that only shrinks as ``j`` grows.
    """
    n = len(times)
    if n <= 2:
        return n
    best = np.full(n, n + 1)
    best[0] = 1
    slack = bound * (1 + 1e-9)
    for i in range(n - 1):
        d = _angles(q[i], q[i + 1:])
        dt = times[i + 1:] - times[i]
        low = np.maximum.accumulate((d - slack) / dt)
        high = np.minimum.accumulate((d + slack) / dt)
        shut = np.flatnonzero(low > high)  # no end past the first shut key can be valid
        reach = n - 1 - i if shut.size == 0 else int(shut[0]) + 1
        ends = np.arange(i + 1, i + 1 + reach)
        valid = np.ones(ends.size, dtype=bool)
        for low_end in range(0, ends.size, 256):  # blocks of ends: a triangle of skipped keys each
            block = ends[low_end:low_end + 256]
            j = np.repeat(block, block - i - 1)
            k = np.arange(j.size) - np.repeat(np.cumsum(block - i - 1) - (block - i - 1), block - i - 1) + i + 1
            u = (times[k] - times[i]) / (times[j] - times[i])
            over = _angles(_slerp(q[i], q[j], u), q[k]) > bound
            owner = np.repeat(np.arange(block.size), block - i - 1)
            bad = np.zeros(block.size, dtype=bool)
            np.logical_or.at(bad, owner, over)
            valid[low_end:low_end + 256] = ~bad
        targets = ends[valid]
        best[targets] = np.minimum(best[targets], best[i] + 1)
    return int(best[-1])


def optimum_check(clips: list[Path], degrees: tuple[float, ...]) -> list[dict]:
    """quatanim's slerp key counts against :func:`optimal_slerp_keys`, per clip and bound, track by track.

    Joint rotations only (as the peer comparison: translations left out), rounded to float32 as a glTF
    file holds them. Tracks quatanim makes one key (every key within the bound of the first) are
    counted apart: the programme keeps both end keys.
    """
    rows = []
    for path in clips:
        animation = as_float32(parse_bvh(path))
        for deg in degrees:
            bound = math.radians(deg)
            reduction = reduce_animation(animation, max_angle=bound)
            worse, better, constant, total, optimum = [], 0, 0, 0, 0
            for track, report in zip(animation.tracks, reduction.tracks, strict=True):
                best = optimal_slerp_keys(np.asarray(track.times), track.rotations, bound)
                if report.keys_out == 1:
                    constant += 1
                    continue
                total += report.keys_out
                optimum += best
                if report.keys_out > best:
                    worse.append({"track": track.name, "keys": report.keys_out, "optimum": best})
                better += report.keys_out < best
            row = {"clip": path.name, "max_angle_deg": deg, "tracks": len(animation.tracks),
                   "one_key_tracks": constant, "quatanim_keys": total, "optimal_keys": optimum,
                   "tracks_over_optimum": worse, "tracks_under_optimum": better,
                   "all_proven_minimal": all(t.minimal for t in reduction.tracks)}
            rows.append(row)
            print(json.dumps({"optimum_check": row}), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", default=str(HERE.parent.parent / "shared" / "assets"))
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--no-peers", action="store_true")
    parser.add_argument("--squad-only", action="store_true", help="only the squad recovery table")
    parser.add_argument("--squad-greedy", action="store_true", help="add the old greedy squad search (slow)")
    parser.add_argument("--cubic-only", action="store_true", help="only cubicspline against slerp")
    parser.add_argument("--throughput-only", action="store_true", help="only the slerp reduction speed")
    parser.add_argument("--squad-speed", action="store_true",
                        help="only `reduce --method squad` (and slerp) as a command on every shared BVH clip")
    parser.add_argument("--baseline", metavar="DIR", help="with --squad-speed: also the quatanim package in DIR")
    parser.add_argument("--optimum-check", action="store_true",
                        help="only slerp key counts against an independent optimum, every shared BVH clip")
    args = parser.parse_args()
    clips = sorted(Path(args.assets, "bvh").glob("cmu_*.bvh"))
    print(f"CPU: {cpu_model()}; Python {platform.python_version()}; numpy {np.__version__}")
    if args.squad_speed:
        squad_speed(sorted(Path(args.assets, "bvh").glob("*.bvh")), args.runs, args.baseline)
        return
    if args.optimum_check:
        optimum_check(sorted(Path(args.assets, "bvh").glob("*.bvh")), (0.03, 0.05, 0.07, 0.6, 0.7, 0.8))
        return
    if args.cubic_only:
        for row in cubic_vs_slerp(clips, args.runs):
            print(json.dumps(row))
        return
    script = None if args.no_peers or args.squad_only else ensure_node()
    if args.throughput_only:
        print(json.dumps({"throughput": throughput(clips, args.runs, script)}))
        return
    if not args.squad_only:
        peer_tables(clips, Path(args.assets), args.runs, script)
    for row in squad_recovery(args.runs, clips, args.squad_greedy):
        print(json.dumps({"squad_recovery": row}))
    if not args.squad_only:
        print(json.dumps({"throughput": throughput(clips, args.runs, script)}))


def peer_tables(clips: list[Path], assets: Path, runs: int, script: Path | None) -> None:
    """Key counts against glTF-Transform and gltfpack at their true errors (without peers: quatanim alone)."""
    for clip in clips:
        for row in compare_clip(clip, script, runs):
            print(json.dumps(row))
    if script is None:
        return
    for asset in sorted(Path(assets, "gltf").glob("*.gl*")):
        gltf = gltf_animation(script, asset)
        if gltf is None:
            print(json.dumps({"asset": asset.name, "skipped": "no LINEAR rotation channel with 3+ keys"}))
            continue
        for row in compare_clip(asset, script, runs, gltf):
            print(json.dumps(row))


if __name__ == "__main__":
    main()
