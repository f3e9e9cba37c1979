"""USD end to end against its floors, measured side by side in one run.

    python benchmarks/usd_end_to_end.py [--runs 5]

Input: 200 prims x 40 keys (orient quatf + translate double3), resampled to
4,000 frames each (800k samples per attribute kind). Every contender runs as a
fresh process, the contenders interleaved, `--runs` rounds; medians and ranges
of wall time and of CPU time (user + system of the process and its children).

* quatanim: ``quatanim resample shot.usdc -o out.usdc``.
* export floor: a process that opens the layer quatanim wrote (it already holds
  the same samples) and exports it again; the ``Export`` call alone is timed
  inside it, and the whole process outside.
* USD-native script: ``Get`` at every frame and ``Set`` on a new stage.
* isolation: quatanim running USD in child processes (the default) against
  ``QUATANIM_USD_ISOLATION=0``: USD -> USD, and USD -> JSON on the same input and on a small one.
* authoring: in one process, ``layer.SetTimeSample`` in a Python loop against
  ``map()`` over the same Vt arrays (outputs compared byte for byte).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from end_to_end import USD_BASELINE, make_usd
from _common import cpu_model

FLOOR = textwrap.dedent('''
    import sys, time
    from pxr import Sdf
    layer = Sdf.Layer.FindOrOpen(sys.argv[1])
    wall, cpu = time.perf_counter(), time.process_time()
    assert layer.Export(sys.argv[2])
    print(time.perf_counter() - wall, time.process_time() - cpu)
''')


def timed(command: list[str], env: dict | None = None) -> tuple[float, float, str]:
    """Wall and CPU seconds (the process and its children) of one run, and its stdout."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(command, check=True, stdout=subprocess.PIPE, text=True, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout


def summary(values: list[float]) -> str:
    return f"{statistics.median(values):.3f} s [{min(values):.3f}-{max(values):.3f}]"


def authoring(runs: int) -> dict:
    from itertools import repeat

    from pxr import Sdf, Vt

    prims, frames = 200, 4000
    rng = np.random.default_rng(5)
    times = np.arange(frames, dtype=float).tolist()
    data = [(Vt.QuatfArray.FromNumpy(rng.normal(size=(frames, 4)).astype(np.float32)),
             Vt.Vec3dArray.FromNumpy(rng.normal(size=(frames, 3)))) for _ in range(prims)]

    def build(method: str):
        layer = Sdf.Layer.CreateAnonymous(".usdc")
        with Sdf.ChangeBlock():
            for p, (quats, vectors) in enumerate(data):
                spec = Sdf.CreatePrimInLayer(layer, f"/W/p{p}")
                spec.specifier = Sdf.SpecifierDef
                for name, type_name, values in (("xformOp:orient", Sdf.ValueTypeNames.Quatf, quats),
                                                ("xformOp:translate", Sdf.ValueTypeNames.Double3, vectors)):
                    path = Sdf.AttributeSpec(spec, name, type_name).path
                    if method == "loop":
                        for t, v in zip(times, values, strict=True):
                            layer.SetTimeSample(path, t, v)
                    else:
                        any(map(layer.SetTimeSample, repeat(path, frames), times, values))
        return layer

    results: dict = {"loop": [], "map": []}
    texts = {}
    for _ in range(runs):
        for method in ("loop", "map"):
            start = time.process_time()
            layer = build(method)
            results[method].append(time.process_time() - start)
            texts[method] = layer.ExportToString()
    results["identical"] = texts["loop"] == texts["map"]
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    quatanim = [sys.executable, "-m", "quatanim"]
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as folder:
        usd = os.path.join(folder, "shot.usdc")
        make_usd(usd)
        small = os.path.join(folder, "small.usda")
        with open(small, "w") as handle:
            handle.write('#usda 1.0\ndef Xform "a"\n{\n    double3 xformOp:translate.timeSamples = '
                         '{ 0: (0, 0, 0), 10: (1, 2, 3) }\n'
                         '    uniform token[] xformOpOrder = ["xformOp:translate"]\n}\n')
        ours = os.path.join(folder, "ours.usdc")
        subprocess.run([*quatanim, "resample", usd, "-o", ours], check=True)
        scripts = {}
        for name, text in (("floor.py", FLOOR), ("native.py", USD_BASELINE)):
            scripts[name] = os.path.join(folder, name)
            with open(scripts[name], "w") as handle:
                handle.write(text)
        no_isolation = {**os.environ, "QUATANIM_USD_ISOLATION": "0"}
        contenders = {
            "quatanim usd->usdc": ([*quatanim, "resample", usd, "-o", os.path.join(folder, "o.usdc")], None),
            "quatanim usd->usdc in-process": ([*quatanim, "resample", usd, "-o", os.path.join(folder, "i.usdc")],
                                              no_isolation),
            "floor process (open + export)": ([sys.executable, scripts["floor.py"], ours,
                                               os.path.join(folder, "f.usdc")], None),
            "USD-native Get+Set script": ([sys.executable, scripts["native.py"], usd,
                                           os.path.join(folder, "n.usdc")], None),
            "usd->json isolated": ([*quatanim, "resample", usd, "-o", os.path.join(folder, "o.json")], None),
            "usd->json in-process": ([*quatanim, "resample", usd, "-o", os.path.join(folder, "p.json")],
                                     no_isolation),
            "small usd->json isolated": ([*quatanim, "resample", small, "-o", os.path.join(folder, "s.json")], None),
            "small usd->json in-process": ([*quatanim, "resample", small, "-o", os.path.join(folder, "t.json")],
                                           no_isolation),
        }
        wall: dict[str, list[float]] = {name: [] for name in contenders}
        cpu: dict[str, list[float]] = {name: [] for name in contenders}
        export_wall, export_cpu = [], []
        for _ in range(args.runs):
            for name, (command, env) in contenders.items():
                w, c, out = timed(command, env)
                wall[name].append(w)
                cpu[name].append(c)
                if name.startswith("floor"):
                    ew, ec = map(float, out.split())
                    export_wall.append(ew)
                    export_cpu.append(ec)
    authored = authoring(args.runs)
    load_after = os.getloadavg()

    print(f"CPU: {cpu_model()}, {os.cpu_count()} cores; load average {load_before[0]:.2f} before, "
          f"{load_after[0]:.2f} after; Python {platform.python_version()}; {args.runs} interleaved runs")
    for name in contenders:
        print(f"  {name:32s} wall {summary(wall[name])}   cpu {summary(cpu[name])}")
    print(f"  {'Export call alone (the floor)':32s} wall {summary(export_wall)}   cpu {summary(export_cpu)}")
    q = statistics.median(wall["quatanim usd->usdc"])
    qc = statistics.median(cpu["quatanim usd->usdc"])
    floor_w, floor_c = statistics.median(export_wall), statistics.median(export_cpu)
    process_w = statistics.median(wall["floor process (open + export)"])
    native_w = statistics.median(wall["USD-native Get+Set script"])
    print(f"quatanim / export floor: {q / floor_w:.2f}x wall, {qc / floor_c:.2f}x cpu (goal <= 1.3x); "
          f"/ floor process: {q / process_w:.2f}x wall; USD-native script / quatanim: {native_w / q:.2f}x")
    usd_in = statistics.median(wall["quatanim usd->usdc in-process"])
    print(f"isolation overhead, usd->usdc: {(q - usd_in) * 1e3:+.0f} ms wall ({q:.3f} s vs {usd_in:.3f} s)")
    for size in ("", "small "):
        iso = statistics.median(wall[f"{size}usd->json isolated"])
        inproc = statistics.median(wall[f"{size}usd->json in-process"])
        print(f"isolation overhead, {size or 'large '}usd->json: {(iso - inproc) * 1e3:+.0f} ms wall "
              f"({iso:.3f} s vs {inproc:.3f} s)")
    print(f"authoring 800k samples: loop {summary(authored['loop'])} cpu, map {summary(authored['map'])} cpu "
          f"-> {statistics.median(authored['loop']) / statistics.median(authored['map']):.2f}x; "
          f"identical output: {authored['identical']}")
    print(json.dumps({"wall": wall, "cpu": cpu, "export_wall": export_wall, "export_cpu": export_cpu}))


if __name__ == "__main__":
    main()
