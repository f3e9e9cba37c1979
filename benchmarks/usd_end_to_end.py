"""USD end to end against its floors, per phase, and every authoring path of USD's Python API, in one run.

    python benchmarks/usd_end_to_end.py [--runs 5]

Input: 200 prims x 40 keys (orient quatf + translate double3), resampled to
4,000 frames each (800k samples per attribute kind, 1.6M time samples in
all). Every contender runs as a fresh process, the contenders interleaved,
`--runs` rounds; medians and ranges of wall time and of CPU time (user +
system of the process and its children). Decide by CPU time and by ratios:
the machine may be shared.

* quatanim: ``quatanim resample shot.usdc -o out.usdc``, with USD in child
  processes (the default) and in-process (``QUATANIM_USD_ISOLATION=0``).
* export floor: a process that opens the layer quatanim wrote (it already holds
  the same samples) and exports it again; the ``Export`` call alone is timed
  inside it (the floor), and the whole process outside.
* USD-native script: ``Get`` at every frame and ``Set`` on a new stage.
* phases: quatanim's in-process pipeline in a fresh process, CPU time per
  phase (start-up and imports, reading, resampling, building the layer, USD's
  export of it without the resampled samples, the crate patch that writes
  them into the file, the check that reopens it, the fallback's
  ``SetTimeSample`` calls -- zero when the patch is taken -- and fsync).
* isolation on small and large USD -> JSON runs.
* authoring paths, in one process, interleaved: every way USD's Python API
  offers to put the same 1.6M samples into a layer, each checked to author the
  same layer as the ``SetTimeSample`` loop (the layers' text compared). The
  ``map()`` path is quatanim's fallback when the crate patch declines.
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
from collections import deque
from collections.abc import Callable
from itertools import repeat

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import cpu_model
from end_to_end import USD_BASELINE, make_usd

FLOOR = textwrap.dedent('''
    import sys, time
    from pxr import Sdf
    layer = Sdf.Layer.FindOrOpen(sys.argv[1])
    wall, cpu = time.perf_counter(), time.process_time()
    assert layer.Export(sys.argv[2])
    print(time.perf_counter() - wall, time.process_time() - cpu)
''')

# quatanim's own phases, in the order `quatanim resample in.usdc -o out.usdc` runs them in-process. The writer's
# steps are wrapped to split USD's export (of the layer without the resampled samples) from the crate patch and
# its check; Vt arrays and SetTimeSample calls are the fallback's (zero when the patch is taken).
PHASES = textwrap.dedent('''
    import json, os, sys, time
    marks = [("process start", time.process_time())]
    def mark(name):
        marks.append((name, time.process_time()))
    import quatanim.cli, quatanim.pipeline  # noqa: F401
    mark("import quatanim")
    import pxr.Sdf, pxr.Usd, pxr.UsdGeom, pxr.UsdSkel, pxr.UsdUtils  # noqa: F401
    mark("import pxr")
    from quatanim.io.usd import crate, reading, vt, writing
    animation = reading.read_stage(sys.argv[1])
    mark("read the stage")
    animation = animation.resample(times=animation.grid())
    mark("resample")
    spent = {"USD export (without the samples)": 0.0, "crate patch": 0.0, "check (reopen with Sdf)": 0.0,
             "fallback: SetTimeSample calls": 0.0}
    def timed(name, function):
        def wrapper(*args):
            start = time.process_time()
            try:
                return function(*args)
            finally:
                spent[name] += time.process_time() - start
        return wrapper
    writing._export_layer = timed("USD export (without the samples)", writing._export_layer)
    crate.patch = timed("crate patch", crate.patch)
    writing._check_patched = timed("check (reopen with Sdf)", writing._check_patched)
    vt.set_samples = timed("fallback: SetTimeSample calls", vt.set_samples)
    with vt.deferring_samples():
        layer = writing._layer_for(animation, sys.argv[2], False, None, sys.argv[2])
        mark("build the layer")
        writing._export(layer, sys.argv[2], sys.argv[2])
    mark("export and patch")
    fd = os.open(sys.argv[2], os.O_RDONLY)
    os.fsync(fd)
    os.close(fd)
    mark("fsync")
    steps = {name: now - before for (name, now), (_, before) in zip(marks[1:], marks[:-1])}
    steps = {"process start": marks[0][1], **{k: steps[k] for k in list(steps)[:4]},
             "reopen, flatten, the rest": steps["build the layer"], **spent, "fsync": steps["fsync"]}
    print(json.dumps(steps))
''')

PRIMS, FRAMES = 200, 4000


def timed(command: list[str], env: dict | None = None) -> tuple[float, float, str]:
    """Wall and CPU seconds (the process and its children) of one fresh process, and its stdout."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(command, check=True, stdout=subprocess.PIPE, text=True, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout


def summary(values: list[float]) -> str:
    return f"{statistics.median(values):.3f} s [{min(values):.3f}-{max(values):.3f}]"


def _samples(seed: int = 5) -> list[tuple]:
    """Per prim: (quatf Vt array, double3 Vt array), FRAMES samples each."""
    from pxr import Vt

    rng = np.random.default_rng(seed)
    return [(Vt.QuatfArray.FromNumpy(rng.normal(size=(FRAMES, 4)).astype(np.float32)),
             Vt.Vec3dArray.FromNumpy(rng.normal(size=(FRAMES, 3)))) for _ in range(PRIMS)]


def _attributes(layer) -> list[tuple]:
    """The 200 prims' (orient path, translate path), as Sdf specs without samples."""
    from pxr import Sdf

    paths = []
    with Sdf.ChangeBlock():
        for p in range(PRIMS):
            spec = Sdf.CreatePrimInLayer(layer, f"/W/p{p}")
            spec.specifier = Sdf.SpecifierDef
            paths.append(tuple(Sdf.AttributeSpec(spec, name, type_name).path for name, type_name in (
                ("xformOp:orient", Sdf.ValueTypeNames.Quatf), ("xformOp:translate", Sdf.ValueTypeNames.Double3))))
        layer.GetPrimAtPath("/W").specifier = Sdf.SpecifierDef  # as Usd's DefinePrim makes it
    return paths


class AuthoringPaths:
    """Every way USD's Python API offers to put the same 1.6M samples into a layer.

    Each method builds the layer and returns it (or the reason USD refused);
    the layer authored by ``map()`` over Vt arrays, quatanim's path, is the
    reference every other one is compared with.
    """

    def __init__(self, folder: str):
        self.data = _samples()
        self.times = np.arange(FRAMES, dtype=float).tolist()
        reference = self.map_vt()
        self.reference_text = reference.ExportToString()
        self.crate = os.path.join(folder, "samples.usdc")
        reference.Export(self.crate)
        self.reference = reference

    def _by_layer(self, put: Callable) -> object:
        from pxr import Sdf

        layer = Sdf.Layer.CreateAnonymous(".usdc")
        with Sdf.ChangeBlock():
            for attr_paths, values in zip(_attributes(layer), self.data, strict=True):
                for path, vt in zip(attr_paths, values, strict=True):
                    put(layer, path, vt)
        return layer

    def loop(self) -> object:
        def put(layer, path, vt):
            for t, v in zip(self.times, vt, strict=True):
                layer.SetTimeSample(path, t, v)
        return self._by_layer(put)

    def map_vt(self) -> object:
        return self._by_layer(lambda layer, path, vt: deque(
            map(layer.SetTimeSample, repeat(path, FRAMES), self.times, vt), maxlen=0))

    def map_prebuilt(self) -> object:  # building the Gf values is counted
        return self._by_layer(lambda layer, path, vt: deque(
            map(layer.SetTimeSample, repeat(path, FRAMES), self.times, list(vt)), maxlen=0))

    def usd_set(self) -> object:
        from pxr import Sdf, Usd

        stage = Usd.Stage.CreateInMemory(".usdc")
        prims = [stage.DefinePrim(f"/W/p{p}") for p in range(PRIMS)]
        attrs = [(prim.CreateAttribute("xformOp:orient", Sdf.ValueTypeNames.Quatf, custom=False),
                  prim.CreateAttribute("xformOp:translate", Sdf.ValueTypeNames.Double3, custom=False))
                 for prim in prims]
        codes = [Usd.TimeCode(t) for t in self.times]
        with Sdf.ChangeBlock():
            for pair, values in zip(attrs, self.data, strict=True):
                for attr, vt in zip(pair, values, strict=True):
                    deque(map(attr.Set, vt, codes), maxlen=0)
        self.stage = stage  # the stage owns its root layer: Python holds only a weak handle to it
        return stage.GetRootLayer()

    def parse_usda(self) -> object:  # a lower bound for the text route: generating the text is not counted
        from pxr import Sdf

        layer = Sdf.Layer.CreateAnonymous(".usdc")
        layer.ImportFromString(self.reference_text)
        return layer

    def copy_spec(self) -> object:  # from a usdc already holding the samples, as if quatanim had written one
        from pxr import Sdf

        source = Sdf.Layer.OpenAsAnonymous(self.crate)
        layer = Sdf.Layer.CreateAnonymous(".usdc")
        Sdf.CreatePrimInLayer(layer, "/W").specifier = Sdf.SpecifierDef
        with Sdf.ChangeBlock():
            for p in range(PRIMS):
                Sdf.CopySpec(source, f"/W/p{p}", layer, f"/W/p{p}")
        return layer

    def stitch(self) -> object:  # from an in-memory layer already holding the samples
        from pxr import Sdf, UsdUtils

        layer = Sdf.Layer.CreateAnonymous(".usdc")
        UsdUtils.StitchLayers(layer, self.reference)
        return layer

    def set_info(self) -> object:
        from pxr import Gf, Sdf

        layer = Sdf.Layer.CreateAnonymous(".usdc")
        spec = layer.GetAttributeAtPath(_attributes(layer)[0][0])
        refusals = []
        for value in ({0.0: Gf.Quatf(1, 0, 0, 0)}, {0.0: (1.0, 0.0, 0.0, 0.0)}, {"0": Gf.Quatf(1, 0, 0, 0)}):
            try:
                spec.SetInfo("timeSamples", value)
            except Exception as exc:  # the refusal is the measurement
                refusals.append(" ".join(str(exc).split()))
            else:
                return layer
        return f"refused: {'; '.join(sorted(set(refusals)))}"

    def contenders(self) -> dict[str, Callable[[], object]]:
        return {
            "SetTimeSample, Python loop": self.loop,
            "SetTimeSample via map() over Vt (fallback)": self.map_vt,
            "SetTimeSample via map(), Gf prebuilt": self.map_prebuilt,
            "Usd.Attribute.Set + Usd.TimeCode": self.usd_set,
            "ImportFromString usda (parse only)": self.parse_usda,
            "Sdf.CopySpec from a usdc of samples": self.copy_spec,
            "UsdUtils.StitchLayers from a layer": self.stitch,
            "AttributeSpec.SetInfo('timeSamples')": self.set_info,
        }


def authoring(folder: str, runs: int) -> dict:
    """CPU seconds of each authoring path, interleaved; whether each authored the reference layer."""
    built = AuthoringPaths(folder)
    paths, reference = built.contenders(), built.reference_text
    cpu: dict[str, list[float]] = {name: [] for name in paths}
    same: dict[str, object] = {}
    for _ in range(runs):
        for name, build in paths.items():
            start = time.process_time()
            layer = build()
            cpu[name].append(time.process_time() - start)
            same[name] = layer if isinstance(layer, str) else layer.ExportToString() == reference
            del layer
    return {"cpu": cpu, "same": same}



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
        for name, text in (("floor.py", FLOOR), ("native.py", USD_BASELINE), ("phases.py", PHASES)):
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
            "phases (in-process pipeline)": ([sys.executable, scripts["phases.py"], usd,
                                              os.path.join(folder, "p.usdc")], None),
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
        phase_cpu: dict[str, list[float]] = {}
        for _ in range(args.runs):
            for name, (command, env) in contenders.items():
                w, c, out = timed(command, env)
                wall[name].append(w)
                cpu[name].append(c)
                if name.startswith("floor"):
                    ew, ec = map(float, out.split())
                    export_wall.append(ew)
                    export_cpu.append(ec)
                elif name.startswith("phases"):
                    for phase, seconds in json.loads(out).items():
                        phase_cpu.setdefault(phase, []).append(seconds)
        authored = authoring(folder, args.runs)
    load_after = os.getloadavg()
    report(args.runs, load_before, load_after, wall, cpu, export_wall, export_cpu, phase_cpu, authored)


def report(runs, load_before, load_after, wall, cpu, export_wall, export_cpu, phase_cpu, authored) -> None:
    median = statistics.median
    print(f"CPU: {cpu_model()}, {os.cpu_count()} cores; load average {load_before[0]:.2f} before, "
          f"{load_after[0]:.2f} after; Python {platform.python_version()}; {runs} interleaved runs")
    for name in wall:
        print(f"  {name:32s} wall {summary(wall[name])}   cpu {summary(cpu[name])}")
    print(f"  {'Export call alone (the floor)':32s} wall {summary(export_wall)}   cpu {summary(export_cpu)}")
    q, qc = median(wall["quatanim usd->usdc"]), median(cpu["quatanim usd->usdc"])
    floor_w, floor_c = median(export_wall), median(export_cpu)
    native_w, native_c = median(wall["USD-native Get+Set script"]), median(cpu["USD-native Get+Set script"])
    print(f"quatanim / export floor: {q / floor_w:.2f}x wall, {qc / floor_c:.2f}x cpu (goal <= 1.3x); "
          f"/ floor process: {q / median(wall['floor process (open + export)']):.2f}x wall, "
          f"{qc / median(cpu['floor process (open + export)']):.2f}x cpu")
    print(f"USD-native script / quatanim: {native_w / q:.2f}x wall, {native_c / qc:.2f}x cpu")
    print("phases of the in-process pipeline, cpu (median [range]; share of the Export floor):")
    for phase, values in phase_cpu.items():
        print(f"  {phase:32s} {summary(values)}   {median(values) / floor_c:5.2f}x floor")
    total = sum(median(v) for v in phase_cpu.values())
    print(f"  {'sum of the medians':32s} {total:.3f} s         {total / floor_c:5.2f}x floor")
    for kind, inproc in (("usd->usdc", "quatanim usd->usdc in-process"), ("large usd->json", "usd->json in-process"),
                         ("small usd->json", "small usd->json in-process")):
        iso = {"usd->usdc": "quatanim usd->usdc"}.get(kind, inproc.replace("in-process", "isolated"))
        print(f"isolation overhead, {kind}: {(median(cpu[iso]) - median(cpu[inproc])) * 1e3:+.0f} ms cpu, "
              f"{(median(wall[iso]) - median(wall[inproc])) * 1e3:+.0f} ms wall")
    ours = median(authored["cpu"]["SetTimeSample via map() over Vt (fallback)"])
    print("authoring 1.6M samples into a layer, cpu (median [range]; / ours; same layer as ours):")
    for name, values in authored["cpu"].items():
        print(f"  {name:40s} {summary(values)}  {median(values) / ours:5.2f}x  {authored['same'][name]}")
    print(json.dumps({"wall": wall, "cpu": cpu, "export_wall": export_wall, "export_cpu": export_cpu,
                      "phases_cpu": phase_cpu, "authoring_cpu": authored["cpu"]}))


if __name__ == "__main__":
    main()
