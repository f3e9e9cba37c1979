"""The CLI end to end on files, against the straightforward script a user would write.

    pip install ".[bench]"
    python benchmarks/end_to_end.py [--repeat R]

* JSON: 10 tracks x 100 keys, resampled to 500,000 samples in all, against a
  script that uses json and scipy's Slerp.
* USD: 200 prims x 4,000 frames (orient quatf + translate double3), against a
  script that calls USD's own `Get` at every frame and `Set` on a new stage.
* Start-up: `quatanim --help` against a bare `python -c "import click, numpy"`.

Every contender runs as a fresh process (imports included), best of R. The JSON
part runs its contenders interleaved (``--runs``, default 5) and prints the median
and range of wall and CPU time (user + system, from ``wait4``). ``--only json``
runs the JSON part alone; ``--before DIR`` adds the quatanim found in DIR (say, a
``git worktree`` of an older commit) to it, with a byte comparison of the outputs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

JSON_BASELINE = textwrap.dedent('''
    import json, sys
    import numpy as np
    from scipy.spatial.transform import Rotation, Slerp
    src, dst = sys.argv[1:3]
    doc = json.load(open(src))
    start = min(t["times"][0] for t in doc["tracks"])
    end = max(t["times"][-1] for t in doc["tracks"])
    grid = start + np.arange(int(np.floor(end - start + 1e-9)) + 1) * 1.0
    out = []
    for t in doc["tracks"]:
        times = np.array(t["times"])
        held = np.clip(grid, times[0], times[-1])
        q = Slerp(times, Rotation.from_quat(np.array(t["rotations"])[:, [1, 2, 3, 0]]))(held).as_quat()[:, [3, 0, 1, 2]]
        p = np.array(t["translations"])
        p = np.stack([np.interp(grid, times, p[:, d]) for d in range(3)], axis=1)
        out.append({"name": t["name"], "times": grid.tolist(), "rotations": q.tolist(), "translations": p.tolist()})
    json.dump({"format": "quatanim", "version": 1, "time_codes_per_second": doc.get("time_codes_per_second", 24),
               "tracks": out}, open(dst, "w"))
''')

USD_BASELINE = textwrap.dedent('''
    import sys
    from pxr import Usd, UsdGeom
    src, dst = sys.argv[1:3]
    stage = Usd.Stage.Open(src)
    out = Usd.Stage.CreateNew(dst)
    out.SetTimeCodesPerSecond(stage.GetTimeCodesPerSecond())
    frames = range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1)
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Xformable):
            continue
        target = out.DefinePrim(prim.GetPath(), prim.GetTypeName())
        for op in UsdGeom.Xformable(prim).GetOrderedXformOps():
            attr = op.GetAttr()
            if attr.GetNumTimeSamples():
                new = target.CreateAttribute(attr.GetName(), attr.GetTypeName())
                for t in frames:
                    new.Set(attr.Get(t), t)
        target.CreateAttribute("xformOpOrder", UsdGeom.Xformable(prim).GetXformOpOrderAttr().GetTypeName()).Set(
            UsdGeom.Xformable(prim).GetXformOpOrderAttr().Get())
    out.Save()
''')


def best_of(command: list[str], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - start)
    return best


def measured(command: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + system) of one fresh child process."""
    start = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, cwd=tempfile.gettempdir())
    _, status, usage = os.wait4(child.pid, 0)
    if os.waitstatus_to_exitcode(status):
        raise SystemExit(f"{command} failed")
    return time.perf_counter() - start, usage.ru_utime + usage.ru_stime


def interleaved(contenders: dict[str, list[str]], runs: int) -> dict[str, tuple[list[float], list[float]]]:
    """Wall and CPU times of each contender over `runs` rounds, one run of each per round."""
    times: dict[str, tuple[list[float], list[float]]] = {name: ([], []) for name in contenders}
    for _ in range(runs):
        for name, command in contenders.items():
            wall, cpu = measured(command)
            times[name][0].append(wall)
            times[name][1].append(cpu)
    return times


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.2f} s [{min(values):.2f}-{max(values):.2f}]"


def json_part(folder: str, quatanim: list[str], runs: int, before: str | None = None) -> None:
    src = os.path.join(folder, "in.json")
    make_json(src)
    baseline = os.path.join(folder, "baseline_json.py")
    with open(baseline, "w") as handle:
        handle.write(JSON_BASELINE)
    contenders = {
        "quatanim": [*quatanim, "resample", src, "-o", os.path.join(folder, "ours.json")],
        "json + scipy script": [sys.executable, baseline, src, os.path.join(folder, "theirs.json")],
    }
    if before:  # an older quatanim, from its own source folder
        contenders["before"] = ["env", f"PYTHONPATH={os.path.abspath(before)}", *quatanim, "resample", src, "-o",
                                os.path.join(folder, "before.json")]
    results = interleaved(contenders, runs)
    (ours_wall, ours_cpu), (theirs_wall, theirs_cpu) = results["quatanim"], results["json + scipy script"]
    print(f"JSON 500k samples ({runs} interleaved runs, median [range]):")
    print(f"  quatanim             wall {spread(ours_wall)}  cpu {spread(ours_cpu)}")
    print(f"  json + scipy script  wall {spread(theirs_wall)}  cpu {spread(theirs_cpu)}")
    print(f"  ratio: wall {statistics.median(theirs_wall) / statistics.median(ours_wall):.2f}x, "
          f"cpu {statistics.median(theirs_cpu) / statistics.median(ours_cpu):.2f}x (target >= 3x)")
    if before:
        before_wall, before_cpu = results["before"]
        with open(os.path.join(folder, "ours.json"), "rb") as a, open(os.path.join(folder, "before.json"), "rb") as b:
            same = a.read() == b.read()
        print(f"  --before             wall {spread(before_wall)}  cpu {spread(before_cpu)}  "
              f"({'byte-identical output' if same else 'OUTPUT DIFFERS'}; "
              f"before / now: cpu {statistics.median(before_cpu) / statistics.median(ours_cpu):.2f}x)")


def make_json(path: str) -> None:
    rng = np.random.default_rng(3)
    tracks = []
    for k in range(10):
        times = np.sort(rng.choice(np.arange(1, 49_999), 98, replace=False)).astype(float)
        times = np.concatenate([[0.0], times, [49_999.0]])
        q = rng.normal(size=(100, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        tracks.append({"name": f"joint{k}", "times": times.tolist(), "rotations": q.tolist(),
                       "translations": rng.normal(size=(100, 3)).tolist()})
    with open(path, "w") as handle:
        json.dump({"time_codes_per_second": 24, "tracks": tracks}, handle)


def make_usd(path: str, prims: int = 200, frames: int = 4000, keys: int = 40) -> None:
    from pxr import Gf, Usd, UsdGeom

    rng = np.random.default_rng(4)
    stage = Usd.Stage.CreateNew(path)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(frames - 1)
    key_times = np.linspace(0, frames - 1, keys)
    for p in range(prims):
        xf = UsdGeom.Xform.Define(stage, f"/World/p{p}")
        translate, orient = xf.AddTranslateOp(), xf.AddOrientOp()
        q = rng.normal(size=(keys, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        for t, qq, pp in zip(key_times, q, rng.normal(size=(keys, 3)), strict=True):
            orient.Set(Gf.Quatf(*map(float, qq)), float(t))
            translate.Set(Gf.Vec3d(*map(float, pp)), float(t))
    stage.Save()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--runs", type=int, default=5, help="interleaved runs of the JSON contenders")
    parser.add_argument("--only", choices=["json"], help="run only this part")
    parser.add_argument("--before", metavar="DIR", help="also run the JSON part with the quatanim in DIR")
    args = parser.parse_args()
    quatanim = [sys.executable, "-m", "quatanim"]
    with tempfile.TemporaryDirectory() as folder:
        json_part(folder, quatanim, args.runs, args.before)
        if args.only == "json":
            return
        baseline = os.path.join(folder, "baseline.py")

        usd = os.path.join(folder, "shot.usdc")
        make_usd(usd)
        with open(baseline, "w") as handle:
            handle.write(USD_BASELINE)
        ours = best_of([*quatanim, "resample", usd, "-o", os.path.join(folder, "ours.usdc")], args.repeat)
        theirs = best_of([sys.executable, baseline, usd, os.path.join(folder, "theirs.usdc")], args.repeat)
        print(f"USD 200 prims x 4,000 frames: quatanim {ours:.2f} s, USD Get+Set script {theirs:.2f} s "
              f"-> {theirs / ours:.2f}x (target >= 3x; see usd_end_to_end.py for the export-floor ratio)")

    bare = best_of([sys.executable, "-c", "import click, numpy"], 10)
    helped = best_of([*quatanim, "--help"], 10)
    print(f"startup: quatanim --help {helped * 1e3:.0f} ms, bare import click, numpy {bare * 1e3:.0f} ms "
          f"-> +{(helped - bare) * 1e3:.0f} ms (target <= 150 ms)")


if __name__ == "__main__":
    main()
