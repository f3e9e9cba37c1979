"""Keyframe reduction side by side: quatanim reduce, glTF-Transform resample(), gltfpack.

Usage::

    PYTHONPATH=. python benchmarks/reduce.py [--assets /work/shared/assets] [--runs 5]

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
from _common import cpu_model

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


def squad_recovery(runs: int) -> dict:
    """Sparse smooth keys baked at 60 fps with squad, reduced back at 0.01 degrees (squad and slerp).

    Two key layouts: every 20 frames, and 12 to 30 frames apart at random.
    """
    rng = np.random.default_rng(7)
    out = {}
    for layout in ("even", "uneven"):
        tracks, sparse_keys = [], 0
        for number in range(5):
            count = 12
            gaps = np.full(count - 1, 20.0) if layout == "even" else np.round(rng.uniform(12, 30, count - 1))
            times = np.concatenate([[0.0], np.cumsum(gaps)])
            axis = rng.normal(size=(count, 3))
            steps = quat.from_axis_angle(axis / np.linalg.norm(axis, axis=1, keepdims=True),
                                         rng.uniform(0.2, 0.8, count))
            sparse = Track(f"j{number}", times, _chain(steps))
            sparse_keys += count
            tracks.append(sparse.sample(np.arange(0, times[-1] + 1), method="squad"))
        baked = Animation(tracks, 60.0)
        row = {"sparse_keys": sparse_keys, "baked_keys": sum(len(t) for t in tracks)}
        for method in ("squad", "slerp"):
            wall, _, reduction = timed(lambda m=method, b=baked: reduce_animation(b, method=m), runs)
            row[f"{method}_keys"] = reduction.keys_out
            row[f"{method}_ratio_to_sparse"] = reduction.keys_out / sparse_keys
            row[f"{method}_wall_s"] = wall
        out[layout] = row
    return out


def _chain(steps: np.ndarray) -> np.ndarray:
    keys = [quat.identity()]
    for step in steps[1:]:
        keys.append(quat.multiply(keys[-1], step))
    return np.asarray(keys)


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--assets", default=str(HERE.parent.parent / "shared" / "assets"))
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--no-peers", action="store_true")
    parser.add_argument("--throughput-only", action="store_true", help="only the slerp reduction speed")
    args = parser.parse_args()
    clips = sorted(Path(args.assets, "bvh").glob("cmu_*.bvh"))
    script = None if args.no_peers else ensure_node()
    print(f"CPU: {cpu_model()}; Python {platform.python_version()}; numpy {np.__version__}")
    if args.throughput_only:
        print(json.dumps({"throughput": throughput(clips, args.runs, script)}))
        return
    for clip in clips:
        for row in compare_clip(clip, script, args.runs):
            print(json.dumps(row))
    if script is not None:
        for asset in sorted(Path(args.assets, "gltf").glob("*.gl*")):
            gltf = gltf_animation(script, asset)
            if gltf is None:
                print(json.dumps({"asset": asset.name, "skipped": "no LINEAR rotation channel with 3+ keys"}))
                continue
            for row in compare_clip(asset, script, args.runs, gltf):
                print(json.dumps(row))
    print(json.dumps({"squad_recovery": squad_recovery(1)}))
    print(json.dumps({"throughput": throughput(clips, args.runs, script)}))


if __name__ == "__main__":
    main()
