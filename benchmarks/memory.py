"""Peak memory, wall and CPU time of large JSON work, against the straightforward way, in one run.

    python benchmarks/memory.py [--keys N] [--samples M] [--runs R]

Two workloads, each run R times (default 5), contenders interleaved, every run
a fresh child process measured with ``wait4`` (its own peak RSS and CPU time):

* **load**: a file with one track of N keys (default 1,000,000; rotations and
  translations, random signs, non-uniform times). quatanim's reader against
  ``orjson.loads`` + ``np.array`` per field, the straightforward script.
* **resample**: the same file resampled by the CLI at its default step (about N
  samples), against an older checkout with ``--before``.
* **write**: one track of 1,000 keys resampled to about M samples (default
  10,000,000) and written as JSON by the CLI, against the same resample held
  whole in memory and written with one ``orjson.dumps`` per field (what the
  writer did before streaming). The two outputs are checked byte for byte.

Prints medians and [min-max] ranges.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time

PLAIN_LOAD = textwrap.dedent("""
    import sys
    import numpy as np, orjson
    with open(sys.argv[1], "rb") as handle:
        doc = orjson.loads(handle.read())
    arrays = [np.array(t[k], dtype=np.float64) for t in doc["tracks"] for k in ("times", "rotations", "translations")]
""")

QUATANIM_LOAD = "import sys, quatanim; quatanim.load(sys.argv[1])"

WHOLE_WRITE = textwrap.dedent("""
    import sys
    import numpy as np, orjson
    import quatanim
    src, dst, step = sys.argv[1], sys.argv[2], float(sys.argv[3])
    anim = quatanim.load(src)
    out = anim.resample(step=step)
    dump = lambda a: orjson.dumps(np.ascontiguousarray(a), option=orjson.OPT_SERIALIZE_NUMPY)
    with open(dst, "wb") as f:
        f.write(b'{\\n  "format": "quatanim",\\n  "version": 1,\\n  "time_codes_per_second": %s,\\n'
                b'  "quaternion_order": "wxyz",\\n  "tracks": [\\n' % orjson.dumps(out.time_codes_per_second))
        for i, t in enumerate(out.tracks):
            fields = [(b"name", orjson.dumps(t.name)), (b"times", dump(t.times)), (b"rotations", dump(t.rotations)),
                      (b"translations", dump(t.translations))]
            f.write(b"    {\\n" + b",\\n".join(b'      "%s": %s' % kv for kv in fields) + b"\\n    }")
            f.write(b",\\n" if i < len(out.tracks) - 1 else b"\\n")
        f.write(b"  ]\\n}\\n")
""")


def make_input(path: str, keys: int) -> float:
    """One track of `keys` keys, written by a child process; returns its time span.

    A child, so that this process stays small: Linux carries a process's peak RSS
    over fork and exec into its children's ``ru_maxrss``.
    """
    out = subprocess.run([sys.executable, __file__, "--make-input", path, str(keys)], check=True,
                         capture_output=True, text=True).stdout
    return float(out)


def _write_input(path: str, keys: int) -> float:
    import numpy as np
    import orjson

    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.5, 1.5, keys))
    q = rng.normal(size=(keys, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= rng.choice([-1.0, 1.0], size=(keys, 1))
    doc = {"format": "quatanim", "version": 1, "tracks": [
        {"name": "big", "times": times, "rotations": q, "translations": rng.normal(size=(keys, 3))}]}
    with open(path, "wb") as handle:
        handle.write(orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY))
    return float(times[-1] - times[0])


def measure(command: list[str]) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + system) and peak RSS in MiB of one child process.

    A command starting with ``PYTHONPATH=DIR`` runs with that module path.
    """
    env = dict(os.environ)
    if command[0].startswith("PYTHONPATH="):
        env["PYTHONPATH"] = command[0].split("=", 1)[1]
        command = command[1:]
    start = time.perf_counter()
    # Run outside the source tree, so that `-c` and `-m` import from PYTHONPATH, not the current folder.
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, env=env, cwd=tempfile.gettempdir())
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - start
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode:
        raise SystemExit(f"{command} failed with status {child.returncode}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


def interleaved(contenders: dict[str, list[str]], runs: int) -> dict[str, list[tuple[float, float, float]]]:
    results: dict[str, list[tuple[float, float, float]]] = {name: [] for name in contenders}
    for _ in range(runs):
        for name, command in contenders.items():
            results[name].append(measure(command))
    return results


def summary(values: list[float], unit: str, digits: int) -> str:
    return f"{statistics.median(values):.{digits}f} {unit} [{min(values):.{digits}f}-{max(values):.{digits}f}]"


def report(title: str, results: dict[str, list[tuple[float, float, float]]]) -> None:
    print(title)
    for name, runs in results.items():
        wall, cpu, peak = zip(*runs, strict=True)
        print(f"  {name:<34} wall {summary(list(wall), 's', 2)}  cpu {summary(list(cpu), 's', 2)}  "
              f"peak RSS {summary(list(peak), 'MiB', 0)}")
    first, *others = results
    for name in others:
        ratios = [statistics.median(r[i] for r in results[name]) / statistics.median(r[i] for r in results[first])
                  for i in range(3)]
        print(f"  {name} / {first}: wall {ratios[0]:.2f}x, cpu {ratios[1]:.2f}x, peak RSS {ratios[2]:.2f}x")


def same_bytes(a: str, b: str) -> bool:
    with open(a, "rb") as one, open(b, "rb") as other:
        while True:
            x, y = one.read(1 << 24), other.read(1 << 24)
            if x != y:
                return False
            if not x:
                return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keys", type=int, default=1_000_000)
    parser.add_argument("--samples", type=int, default=10_000_000)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--before", metavar="DIR",
                        help="also run the quatanim found in DIR (e.g. a `git worktree` of an older commit)")
    parser.add_argument("--make-input", nargs=2, metavar=("PATH", "KEYS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.make_input:
        print(_write_input(args.make_input[0], int(args.make_input[1])))
        return
    python = sys.executable
    before = [f"PYTHONPATH={os.path.abspath(args.before)}", python] if args.before else None
    with tempfile.TemporaryDirectory() as folder:
        big = os.path.join(folder, "big.json")
        make_input(big, args.keys)
        scripts = {}
        for name, text in (("plain_load.py", PLAIN_LOAD), ("whole_write.py", WHOLE_WRITE)):
            scripts[name] = os.path.join(folder, name)
            with open(scripts[name], "w") as handle:
                handle.write(text)
        print(f"load: {args.keys:,} keys, {os.path.getsize(big) / 1e6:.0f} MB, {args.runs} interleaved runs")
        contenders = {
            "quatanim.load": [python, "-c", QUATANIM_LOAD, big],
            "orjson.loads + np.array": [python, scripts["plain_load.py"], big],
        }
        if before:
            contenders["quatanim.load (--before)"] = [*before, "-c", QUATANIM_LOAD, big]
        report("", interleaved(contenders, args.runs))

        out = os.path.join(folder, "resampled.json")
        contenders = {"quatanim resample": [python, "-m", "quatanim", "resample", big, "-o", out]}
        if before:
            contenders["quatanim resample (--before)"] = [*before, "-m", "quatanim", "resample", big, "-o",
                                                          os.path.join(folder, "before.json")]
        results = interleaved(contenders, args.runs)
        same = not before or same_bytes(out, os.path.join(folder, "before.json"))
        print(f"resample: the {args.keys:,}-key file at its default step, "
              f"{'byte-identical' if same else 'OUTPUTS DIFFER'}, {args.runs} interleaved runs")
        report("", results)

        small = os.path.join(folder, "small.json")
        span = make_input(small, 1000)
        step = f"{span / (args.samples - 1):.17g}"
        ours, theirs = os.path.join(folder, "ours.json"), os.path.join(folder, "theirs.json")
        contenders = {
            "quatanim resample (streamed)": [python, "-m", "quatanim", "resample", small, "-o", ours, "--step", step],
            "resample whole + orjson per field": [python, scripts["whole_write.py"], small, theirs, step],
        }
        if before:
            contenders["quatanim resample (--before)"] = [*before, "-m", "quatanim", "resample", small, "-o",
                                                          os.path.join(folder, "before.json"), "--step", step]
        results = interleaved(contenders, args.runs)
        identical = same_bytes(ours, theirs) and (not before or same_bytes(ours, os.path.join(folder, "before.json")))
        size = os.path.getsize(ours)
        print(f"write: 1,000 keys to {args.samples:,} samples, {size / 1e6:.0f} MB of JSON, "
              f"{'byte-identical' if identical else 'OUTPUTS DIFFER'}, {args.runs} interleaved runs")
        report("", results)


if __name__ == "__main__":
    main()
