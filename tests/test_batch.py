"""Batch runs: the local pool, farm shards, the report, worker deaths, signals and Dask."""

from __future__ import annotations

import glob
import json
import os
import signal
import subprocess
import sys
import time
import warnings

import pytest
from click.testing import CliRunner

from quatanim import batch, pipeline
from quatanim.cli import main
from quatanim.errors import OptionError


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def write(path, tracks, **top):
    path.write_text(json.dumps({"tracks": tracks, **top}))
    return path


def shot(path, k, keys=2):
    times = [float(i * (4 + k)) for i in range(keys)]
    rotations = [[1, 0, 0, 0] if i % 2 == 0 else [0, 1, 0, 0] for i in range(keys)]
    return write(path, [{"name": "a", "times": times, "rotations": rotations}])


@pytest.fixture
def inputs(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    good = [shot(folder / f"shot{k}.json", k) for k in range(5)]
    bad = folder / "broken.json"
    bad.write_text('{"tracks": [{"name": "a", "times": [1, 0], "translations": [[0,0,0],[0,0,0]]}]}')
    static = write(folder / "static.json", [])
    return good, bad, static


def leftovers(folder):
    return [p.name for p in folder.rglob("*") if ".tmp" in p.name]


def write_empty(path):
    """An empty file committed through quatanim's atomic writer."""
    from quatanim.io import atomic

    with atomic.atomic_path(str(path)) as temp:
        open(temp, "w").close()


# --- shards -------------------------------------------------------------------------------------


@pytest.mark.parametrize("count", [1, 2, 3, 7])
def test_shards_partition_the_sorted_inputs(count):
    inputs = [f"shot{k:02d}.json" for k in range(20)][::-1]
    shards = [batch.select_shard(inputs, index, count) for index in range(count)]
    flat = [name for part in shards for name in part]
    assert sorted(flat) == sorted(inputs) and len(flat) == len(set(flat))
    assert shards[0][0] == "shot00.json"
    if count > 1:
        assert shards[1][0] == "shot01.json"


@pytest.mark.parametrize("text", ["3", "a/b", "2/2", "-1/3", "0/0", "1/"])
def test_bad_shard_is_a_flag_error(tmp_path, inputs, text):
    good, _, _ = inputs
    result = run("resample", good[0], "--output-dir", tmp_path / "out", "--shard", text)
    assert result.exit_code == 2
    assert "--shard" in result.stderr and "expected I/N" in result.stderr
    assert not (tmp_path / "out").exists()


def test_shards_of_one_command_line_cover_every_input_once(tmp_path, inputs):
    good, _, _ = inputs
    out = tmp_path / "out"
    for index in range(3):
        result = run("resample", *good, "--output-dir", out, "--shard", f"{index}/3", "--quiet")
        assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in good)


def test_batch_flags_need_batch_mode(tmp_path, inputs):
    good, _, _ = inputs
    result = run("resample", good[0], "-o", tmp_path / "o.json", "--shard", "0/2")
    assert result.exit_code == 2 and "apply to batch mode" in result.stderr


# --- the report and benign inputs ---------------------------------------------------------------


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_report_has_one_complete_line_per_input(tmp_path, inputs, jobs):
    good, bad, static = inputs
    out, report = tmp_path / "new" / "out", tmp_path / "report.jsonl"
    result = run("resample", good[0], bad, static, good[1], "--output-dir", out, "--jobs", jobs, "--report", report)
    assert result.exit_code == 1
    lines = [json.loads(line) for line in report.read_text().splitlines()]
    assert [line["input"] for line in lines] == [str(good[0]), str(bad), str(static), str(good[1])]
    assert [line["status"] for line in lines] == ["ok", "failed", "unchanged", "ok"]
    for line in lines:
        assert set(line) == {"input", "output", "status", "message", "tracks", "keys", "samples", "seconds"}
        assert line["output"] == str(out / os.path.basename(line["input"]))
        assert line["seconds"] >= 0
    assert lines[0]["tracks"] == 1 and lines[0]["keys"] == 2 and lines[0]["samples"] == 5
    assert lines[3]["samples"] == 6
    assert lines[1]["message"].startswith(f"{bad}: track \"a\", key 1")
    assert lines[0]["message"] is None and lines[2]["tracks"] == 0
    assert f"quatanim: {static}: no animation; written unchanged" in result.stderr
    assert json.loads((out / "static.json").read_text())["tracks"] == []


def test_static_input_is_written_through_in_single_file_mode(tmp_path, inputs):
    _, _, static = inputs
    result = run("resample", static, "-o", tmp_path / "o.json")
    assert result.exit_code == 0
    assert result.stderr == f"quatanim: {static}: no animation; written unchanged\n"
    assert json.loads((tmp_path / "o.json").read_text())["tracks"] == []


def test_static_usd_is_converted_unchanged(tmp_path):
    pytest.importorskip("pxr")
    src = tmp_path / "static.usda"
    src.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\n\ndef Xform "World"\n{\n'
                   '    double3 xformOp:translate = (1, 2, 3)\n'
                   '    uniform token[] xformOpOrder = ["xformOp:translate"]\n}\n')
    result = run("resample", src, "-o", tmp_path / "o.usda")
    assert result.exit_code == 0, result.output
    assert "no animation; written unchanged" in result.stderr
    assert "double3 xformOp:translate = (1, 2, 3)" in (tmp_path / "o.usda").read_text()


def test_report_folder_must_exist_before_any_work(tmp_path, inputs):
    good, _, _ = inputs
    result = run("resample", good[0], "--output-dir", tmp_path / "out", "--report", tmp_path / "no" / "r.jsonl")
    assert result.exit_code == 1 and "folder for this file does not exist" in result.stderr
    assert not (tmp_path / "out").exists()


def test_output_dir_that_is_a_file_is_refused(tmp_path, inputs):
    good, _, _ = inputs
    result = run("resample", good[0], "--output-dir", good[1])
    assert result.exit_code == 2 and "--output-dir" in result.stderr and "is a file" in result.stderr


# --- worker deaths and reruns -------------------------------------------------------------------


def die_on_shot2(source, target, settings):
    """A job whose worker dies on one input, as a crash inside a native library would."""
    if source.endswith("shot2.json"):
        os.kill(os.getpid(), signal.SIGKILL)
    return pipeline.resample_file(source, target, settings)


def test_a_dying_worker_is_reported_by_input_and_the_others_go_on(tmp_path, inputs):
    good, _, _ = inputs
    out = tmp_path / "out"
    pairs = pipeline.batch_outputs(map(str, good), str(out), None)
    tasks = [batch.Task(source, target) for source, target in pairs]
    outcomes = batch.run_local(die_on_shot2, tasks, pipeline.Settings(), jobs=2)
    assert [o.status for o in outcomes] == ["ok", "ok", "failed", "ok", "ok"]
    assert outcomes[2].message == (f"{good[2]}: the worker process died while working on this input "
                                   "(killed by SIGKILL)")
    assert sorted(p.name for p in out.iterdir()) == ["shot0.json", "shot1.json", "shot3.json", "shot4.json"]
    # A rerun (as a farm retries a task) gives the same bytes as an undisturbed run.
    first = {p.name: p.read_bytes() for p in out.iterdir()}
    again = batch.run_local(pipeline.resample_file, tasks, pipeline.Settings(), jobs=2)
    assert all(o.status == "ok" for o in again)
    for name, data in first.items():
        assert (out / name).read_bytes() == data
    clean = tmp_path / "clean"
    run("resample", *good, "--output-dir", clean, "--quiet")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {p.name: p.read_bytes() for p in clean.iterdir()}
    assert leftovers(tmp_path) == []


def die_on_shot1(source, target, settings):
    if source.endswith("shot1.json"):
        os.kill(os.getpid(), signal.SIGKILL)
    return pipeline.resample_file(source, target, settings)


def test_inputs_a_dying_worker_held_are_run_by_another(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    good = [shot(folder / f"shot{k}.json", k) for k in range(40)]
    out = tmp_path / "out"
    tasks = [batch.Task(s, t) for s, t in pipeline.batch_outputs(map(str, good), str(out), None)]
    # 40 inputs on 2 workers: each holds several at once (shot1 and the inputs after it in the second one).
    assert 40 // (4 * 2) > 1 and batch._AHEAD > 1
    outcomes = batch.run_local(die_on_shot1, tasks, pipeline.Settings(), jobs=2)
    assert [o.input for o in outcomes] == [t.input for t in tasks]
    assert [o.status for o in outcomes] == ["ok", "failed", *["ok"] * 38]
    assert outcomes[1].message.endswith("shot1.json: the worker process died while working on this input "
                                        "(killed by SIGKILL)")
    clean = tmp_path / "clean"
    run("resample", *good, "--output-dir", clean, "--quiet")
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in clean.iterdir() if p.name != "shot1.json")
    for path in out.iterdir():
        assert path.read_bytes() == (clean / path.name).read_bytes()
    assert leftovers(tmp_path) == []


def slow_commit_then_die(source, target, settings):
    """shot0's output waits 0.5 s for its commit; meanwhile its worker dies on shot2; shot3 cannot commit."""
    from quatanim.io import atomic

    commit = atomic._commit

    def slow(temp, path, directory, deferred):
        time.sleep(0.5)
        commit(temp, path, directory, deferred)

    def refused(temp, path, directory, deferred):
        os.unlink(temp)
        raise atomic.OutputError("cannot write: disk quota exceeded", atomic.Location(path=path))

    name = os.path.basename(source)
    if name == "shot2.json":
        time.sleep(0.1)
        os.kill(os.getpid(), signal.SIGKILL)
    return resample_committing_with({"shot0.json": slow, "shot3.json": refused}.get(name), source, target, settings)


def resample_committing_with(replacement, source, target, settings):
    """``resample_file`` with the atomic writer's commit (fsync, rename) replaced by `replacement`, unless None."""
    from quatanim.io import atomic

    commit = atomic._commit
    atomic._commit = replacement or commit
    try:
        return pipeline.resample_file(source, target, settings)
    finally:
        atomic._commit = commit


def test_a_death_while_an_earlier_output_commits_is_pinned_to_the_input_being_worked_on(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    good = [shot(folder / f"shot{k}.json", k) for k in range(16)]
    tasks = [batch.Task(s, t) for s, t in pipeline.batch_outputs(map(str, good), str(tmp_path / "out"), None)]
    # Handed out in turn, two each: the first worker holds shot0 and shot2, and starts shot2 while shot0's
    # output is still being committed.
    assert len(tasks) // (4 * 2) == 2
    outcomes = batch.run_local(slow_commit_then_die, tasks, pipeline.Settings(), jobs=2)
    statuses = {os.path.basename(o.input): o.status for o in outcomes}
    assert statuses.pop("shot2.json") == "failed" and statuses.pop("shot3.json") == "failed"
    assert set(statuses.values()) == {"ok"}  # shot0 lost its commit with the worker: it ran again elsewhere
    assert "shot2.json: the worker process died while working on this input" in outcomes[2].message
    assert outcomes[3].message == f"{good[3]}: {tmp_path / 'out' / 'shot3.json'}: cannot write: disk quota exceeded"
    assert (tmp_path / "out" / "shot0.json").exists() and not (tmp_path / "out" / "shot3.json").exists()
    assert leftovers(tmp_path) == []


def test_a_batch_syncs_each_output_folder_once_before_it_returns(tmp_path, inputs, monkeypatch):
    from quatanim.io import atomic

    good, _, _ = inputs
    synced = []

    def record(folder):
        synced.append((folder, sorted(p.name for p in (tmp_path / "out").iterdir())))

    monkeypatch.setattr(atomic, "_fsync_directory", record)
    pairs = pipeline.batch_outputs(map(str, good), str(tmp_path / "out"), None)
    outcomes = batch.run_local(pipeline.resample_file, [batch.Task(s, t) for s, t in pairs], pipeline.Settings())
    assert all(o.status == "ok" for o in outcomes)
    # Once for the folder, after every output is in place: not once per output.
    assert synced == [(str(tmp_path / "out"), sorted(p.name for p in good))]
    synced.clear()
    pipeline.resample_file(str(good[0]), str(tmp_path / "out" / "single.json"), pipeline.Settings())
    assert [folder for folder, _ in synced] == [str(tmp_path / "out")]  # a single output syncs at once


def test_the_pool_syncs_the_output_folders_its_workers_wrote(tmp_path, inputs, monkeypatch):
    from quatanim.io import atomic

    good, _, _ = inputs
    synced = []
    monkeypatch.setattr(atomic, "_fsync_directory", synced.append)  # in this process only, not the workers
    pairs = pipeline.batch_outputs(map(str, good), str(tmp_path / "out"), None)
    outcomes = batch.run_local(die_on_shot2, [batch.Task(s, t) for s, t in pairs], pipeline.Settings(), jobs=2)
    assert [o.status for o in outcomes] == ["ok", "ok", "failed", "ok", "ok"]
    assert synced == [str(tmp_path / "out")]  # also the renames of the worker that was killed


def slow_inputs(folder, count=40, keys=400):
    """Inputs whose outputs take a while to write, a few hundred kB each: the batch holding one back keeps it
    running for the signal, not their size (outputs of gigabytes filled a CI disk)."""
    folder.mkdir()
    return [shot(folder / f"s{k:03d}.json", k % 4, keys) for k in range(count)]


def command_line(pid):
    with open(f"/proc/{pid}/cmdline", "rb") as handle:
        return handle.read().decode(errors="replace")


def children_of(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as handle:
            return [int(p) for p in handle.read().split()]
    except OSError:
        return []


def default_signals():
    """As a shell's foreground job: a test run in the background inherits SIGINT ignored, which quatanim
    (like any program started under nohup) rightly leaves ignored."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)


_resample_file = pipeline.resample_file


def held_back(source, target, settings):
    """``resample_file``, except that the input named by $QUATANIM_TEST_HOLD waits until the file named by
    $QUATANIM_TEST_RELEASE exists (forever if it never does): a batch holding it cannot end on its own, so a
    signal sent to it always finds it running, however slow or fast the machine."""
    if os.path.basename(source) == os.environ.get("QUATANIM_TEST_HOLD"):
        while not os.path.exists(os.environ["QUATANIM_TEST_RELEASE"]):
            time.sleep(0.02)  # back in Python often: a signal's handler runs at once
    return _resample_file(source, target, settings)


# The CLI, with its resample job held back as above; its workers import this module to run the job.
HELD_BACK_CLI = f"""
import sys
sys.path.insert(0, {os.path.dirname(os.path.abspath(__file__))!r})
import test_batch
from quatanim import pipeline
from quatanim.cli import main
pipeline.resample_file = test_batch.held_back
main(sys.argv[1:], prog_name="quatanim")
"""


def start_held_batch(tmp_path, inputs, hold, *extra, jobs="2", step="0.05"):
    """The CLI on `inputs` in a process of its own, with the input named `hold` held back until :func:`release`."""
    cmd = [sys.executable, "-c", HELD_BACK_CLI, "resample", *map(str, inputs), "--output-dir", str(tmp_path / "out"),
           "--step", step, "--jobs", jobs, *extra]
    env = {**os.environ, "QUATANIM_TEST_HOLD": hold, "QUATANIM_TEST_RELEASE": str(tmp_path / "release")}
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=default_signals, env=env)


def release(tmp_path):
    (tmp_path / "release").touch()


# Deadlines that only a hang reaches, on a slow or busy machine: never a measure of speed.
START_DEADLINE, STOP_DEADLINE = 300.0, 120.0


def wait_for_outputs(folder, count, proc, limit=START_DEADLINE):
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline and proc.poll() is None:
        if folder.is_dir() and len([p for p in folder.iterdir() if ".tmp" not in p.name]) >= count:
            return
        time.sleep(0.02)
    proc.kill()
    _, stderr = proc.communicate()
    pytest.fail(f"the batch did not get going: {stderr.decode(errors='replace')[-2000:]}")


def stopped(proc):
    """stderr of `proc` once it has ended on its own (a hang fails the test)."""
    try:
        _, stderr = proc.communicate(timeout=STOP_DEADLINE)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail("the batch did not stop")
    return stderr.decode()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc to find the workers")
def test_killing_a_worker_mid_batch_fails_only_its_input_and_a_rerun_completes(tmp_path):
    inputs = slow_inputs(tmp_path / "in")
    report = tmp_path / "r.jsonl"
    # The last input is held back: the workers are still there when one of them is killed.
    proc = start_held_batch(tmp_path, inputs, inputs[-1].name, "--report", str(report))
    wait_for_outputs(tmp_path / "out", 2, proc)
    workers = [p for p in children_of(proc.pid) if "resource_tracker" not in command_line(p)]
    assert len(workers) == 2, "the workers were not found"
    os.kill(workers[0], signal.SIGKILL)
    release(tmp_path)
    stderr = stopped(proc)
    lines = [json.loads(line) for line in report.read_text().splitlines()]
    failed = [line for line in lines if line["status"] == "failed"]
    if proc.returncode == 0:  # the worker had just finished its last input: nothing was lost
        assert failed == []
    else:
        assert proc.returncode == 1 and len(failed) == 1
        assert "worker process died while working on this input (killed by SIGKILL)" in failed[0]["message"]
    assert "Traceback" not in stderr
    assert leftovers(tmp_path) == []
    rerun = subprocess.run([sys.executable, "-m", "quatanim", "resample", *map(str, inputs), "--output-dir",
                            str(tmp_path / "again"), "--step", "0.05", "--jobs", "2"], capture_output=True, timeout=300)
    assert rerun.returncode == 0
    for line in lines:
        if line["status"] == "ok":
            name = os.path.basename(line["output"])
            assert (tmp_path / "out" / name).read_bytes() == (tmp_path / "again" / name).read_bytes()


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_signal_stops_the_batch_quickly_and_cleanly(tmp_path, signum, status):
    # Quickly: without finishing the inputs the workers are on. One of them is held back for good, so a batch
    # that waited for its workers' inputs would never stop.
    inputs = slow_inputs(tmp_path / "in", count=60)
    proc = start_held_batch(tmp_path, inputs, inputs[5].name)
    wait_for_outputs(tmp_path / "out", 2, proc)
    proc.send_signal(signum)
    stderr = stopped(proc)
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr and "interrupted" in stderr
    assert stderr.splitlines()[-1].startswith("quatanim: interrupted")
    written = [p for p in (tmp_path / "out").iterdir()]
    assert leftovers(tmp_path) == [] and len(written) < len(inputs)
    for path in written:  # every output that exists is whole
        assert json.loads(path.read_text())["tracks"][0]["name"] == "a"


def report_lines(path):
    return {line["input"]: line for line in map(json.loads, path.read_text().splitlines())}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals a POSIX process group")
@pytest.mark.parametrize("after", [1, 6, 25])
@pytest.mark.parametrize("jobs", ["1", "2"])
def test_after_sigterm_the_report_matches_the_files_on_disk_and_a_rerun_completes(tmp_path, after, jobs):
    folder = tmp_path / "in"
    folder.mkdir()
    inputs = [shot(folder / f"s{k:03d}.json", k % 4, keys=400) for k in range(120)]
    report, out = tmp_path / "r.jsonl", tmp_path / "out"
    # The last input is held back, so that the batch is still running when the signal comes; where it lands
    # in the work of the inputs before it is left to chance.
    proc = start_held_batch(tmp_path, inputs, inputs[-1].name, "--report", str(report), jobs=jobs, step="0.1")
    wait_for_outputs(out, after, proc)
    proc.send_signal(signal.SIGTERM)
    stderr = stopped(proc)
    assert proc.returncode == 143 and "Traceback" not in stderr, stderr
    lines = report_lines(report)
    assert sorted(lines) == sorted(map(str, inputs))  # every input has its line: finished, or said not to be
    on_disk = {p.name for p in out.iterdir()}
    assert leftovers(tmp_path) == []
    for line in lines.values():
        name = os.path.basename(line["output"])
        if line["status"] == "ok":
            assert name in on_disk
        else:
            assert line["status"] == "failed" and name not in on_disk
            assert line["message"] == f"{line['input']}: not finished: the batch was interrupted by SIGTERM"
    assert 0 < sum(line["status"] == "ok" for line in lines.values()) < len(inputs)
    written = {name: (out / name).read_bytes() for name in on_disk}
    cmd = [sys.executable, "-m", "quatanim", "resample", *map(str, inputs), "--output-dir", str(out),
           "--step", "0.1", "--jobs", jobs, "--report", str(tmp_path / "again.jsonl")]
    again = subprocess.run(cmd, capture_output=True, timeout=300)
    assert again.returncode == 0
    rerun = report_lines(tmp_path / "again.jsonl")
    assert sorted(rerun) == sorted(lines) and {line["status"] for line in rerun.values()} == {"ok"}
    for name, data in written.items():  # what the interrupted batch committed, a rerun writes the same
        assert (out / name).read_bytes() == data


def sigterm_on_call(count, real):
    """`real`, which sends this process SIGTERM as its `count`-th call returns: the handler runs right there."""
    calls = []

    def wrapper(*args, **kwargs):
        result = real(*args, **kwargs)
        calls.append(args)
        if len(calls) == count:
            os.kill(os.getpid(), signal.SIGTERM)
        return result

    return wrapper


def interrupted_in_process_batch(tmp_path, count=5):
    folder = tmp_path / "in"
    folder.mkdir()
    inputs = [shot(folder / f"s{k}.json", k, keys=40) for k in range(count)]
    tasks = [batch.Task(s, t) for s, t in pipeline.batch_outputs(map(str, inputs), str(tmp_path / "out"), None)]
    done = []
    with pytest.raises(batch.Interrupted):
        batch.run_local(pipeline.resample_file, tasks, pipeline.Settings(step=0.5), jobs=1, on_done=done.append)
    return done


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals this process")
def test_sigterm_while_an_output_is_handed_to_its_commit_thread_is_held_until_its_outcome(tmp_path, monkeypatch):
    # The handler runs after the commit is queued and before submit() returns: raised there, it once left the
    # commit unknown (its temporary file behind when cancelled, its output unreported when renamed).
    from concurrent.futures import ThreadPoolExecutor

    real = ThreadPoolExecutor.submit
    signalling = sigterm_on_call(3, real)
    monkeypatch.setattr(ThreadPoolExecutor, "submit", lambda pool, *a, **k: (
        signalling if pool._thread_name_prefix.startswith("quatanim-commit") else real)(pool, *a, **k))
    done = interrupted_in_process_batch(tmp_path)
    assert [os.path.basename(o.output) for o in done] == ["s0.json", "s1.json", "s2.json"]
    assert all(o.status == "ok" for o in done)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["s0.json", "s1.json", "s2.json"]
    assert leftovers(tmp_path) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals this process")
def test_sigterm_as_the_temporary_file_is_created_leaves_no_temporary(tmp_path, monkeypatch):
    # Raised as the file is created, before its name reaches the writer (inside tempfile.mkstemp, once).
    from quatanim.io import atomic

    monkeypatch.setattr(atomic, "_create_file", sigterm_on_call(3, atomic._create_file))
    done = interrupted_in_process_batch(tmp_path)
    assert [os.path.basename(o.output) for o in done] == ["s0.json", "s1.json"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["s0.json", "s1.json"]
    assert leftovers(tmp_path) == []


def die_while_writing_shot2(source, target, settings):
    """On shot2, the worker is killed half-way through writing the output's temporary file."""
    if source.endswith("shot2.json"):
        from quatanim.io import jsonio

        def half_then_die(animation, path, **options):
            with open(path, "wb") as handle:
                handle.write(b'{"tra')
            os.kill(os.getpid(), signal.SIGKILL)

        jsonio.write = half_then_die  # this worker dies with it: its replacement starts unpatched
    return pipeline.resample_file(source, target, settings)


def test_a_killed_workers_temporary_beside_a_linked_outputs_target_is_removed(tmp_path, inputs):
    good, _, _ = inputs
    out, store = tmp_path / "out", tmp_path / "store"
    out.mkdir()
    store.mkdir()
    (store / "real2.data").write_bytes(b"old")
    (out / "shot2.json").symlink_to(store / "real2.data")  # a pipeline's link into an asset store
    tasks = [batch.Task(s, t) for s, t in pipeline.batch_outputs(map(str, good), str(out), None)]
    outcomes = batch.run_local(die_while_writing_shot2, tasks, pipeline.Settings(), jobs=2)
    assert [o.status for o in outcomes] == ["ok", "ok", "failed", "ok", "ok"]
    assert "the worker process died while working on this input (killed by SIGKILL)" in outcomes[2].message
    assert leftovers(tmp_path) == []  # the temporary was beside real2.data, not beside the link
    assert (out / "shot2.json").is_symlink() and (store / "real2.data").read_bytes() == b"old"


def test_temporaries_of_a_linked_output_are_beside_its_target(tmp_path):
    from quatanim.io import atomic

    (tmp_path / "store").mkdir()
    link = tmp_path / "shot.json"
    link.symlink_to(tmp_path / "store" / "real.data")  # dangling: the first write creates the target
    with atomic.atomic_path(atomic.replaced_path(str(link)), ".json") as temp:
        assert glob.glob(atomic.temporaries_of(str(link))) == [temp]
    assert glob.glob(atomic.temporaries_of(str(link))) == []


# --- Dask ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as local:
        yield local


def test_dask_outputs_equal_local_outputs_and_failures_are_isolated(tmp_path, inputs, cluster):
    good, bad, static = inputs
    report = tmp_path / "dask.jsonl"
    local = run("resample", *good, bad, "--output-dir", tmp_path / "local", "--jobs", "2", "--method", "squad")
    dask = run("resample", *good, bad, static, "--output-dir", tmp_path / "dask", "--method", "squad",
               "--scheduler", cluster.scheduler_address, "--report", report)
    assert local.exit_code == dask.exit_code == 1
    assert f"quatanim: error: {bad}: track \"a\", key 1" in dask.stderr
    assert "quatanim: 1 of 7 inputs failed" in dask.stderr
    for path in good:
        name = path.name
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()
    lines = [json.loads(line) for line in report.read_text().splitlines()]
    assert [line["status"] for line in lines] == ["ok"] * 5 + ["failed", "unchanged"]
    assert leftovers(tmp_path) == []


def test_a_dask_task_defers_its_folder_sync_to_the_end_of_the_batch(tmp_path, inputs, monkeypatch):
    from quatanim.io import atomic

    good, _, _ = inputs
    synced = []
    monkeypatch.setattr(atomic, "_fsync_directory", synced.append)
    (tmp_path / "out").mkdir()
    task = batch.Task(str(good[0]), str(tmp_path / "out" / "shot0.json"))
    outcome, folders = batch._DaskTask(pipeline.resample_file, pipeline.Settings())(task)
    assert outcome.status == "ok" and (tmp_path / "out" / "shot0.json").exists()
    assert synced == [] and folders == [str(tmp_path / "out")]  # renamed, its folder left to the batch's end


def test_a_dask_batch_syncs_each_output_folder_on_every_worker_once(tmp_path, inputs, monkeypatch):
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")
    from quatanim.io import atomic

    good, _, _ = inputs
    synced = []
    monkeypatch.setattr(atomic, "_fsync_directory", synced.append)  # the workers are threads of this process
    pairs = pipeline.batch_outputs(map(str, good), str(tmp_path / "out"), None)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                                  silence_logs=50) as local:
        outcomes = batch.run_dask(pipeline.resample_file, [batch.Task(s, t) for s, t in pairs],
                                  pipeline.Settings(), local.scheduler_address)
    assert [o.status for o in outcomes] == ["ok"] * 5
    assert synced == [str(tmp_path / "out")] * 2


def test_dask_with_shards(tmp_path, inputs, cluster):
    good, _, _ = inputs
    for index in range(2):
        result = run("resample", *good, "--output-dir", tmp_path / "out", "--shard", f"{index}/2",
                     "--scheduler", cluster.scheduler_address)
        assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in good)


def test_unreachable_scheduler_is_one_line_within_the_timeout(tmp_path, inputs):
    pytest.importorskip("distributed", reason="the distributed extra is not installed")
    good, _, _ = inputs
    # The deadline is the hang guard (the client's own timeout is 10 s); how soon it gives up is not measured.
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(good[0]), "--output-dir",
                           str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9"],
                          capture_output=True, text=True, timeout=STOP_DEADLINE)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quatanim: error: cannot reach the Dask scheduler at tcp://127.0.0.1:9")
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


@pytest.mark.parametrize("address", ["bogus address", "tcp://", "tcp://host", "host:port", "tcp://host:0",
                                     "tcp://host:65536", "udp://host:8786", "tcp://a b:8786"])
def test_malformed_scheduler_address_is_refused_before_connecting(address, monkeypatch):
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")

    def no_client(*args, **kwargs):
        raise AssertionError("a Client was created for a malformed address")

    monkeypatch.setattr(distributed.Client, "__init__", no_client)
    with pytest.raises(OptionError, match="expected a Dask scheduler address") as caught:
        batch.run_dask(pipeline.resample_file, [batch.Task("a.json", "b.json")], None, address)
    assert caught.value.parameter == "scheduler"


@pytest.mark.parametrize("address", ["tcp://10.0.0.5:8786", "10.0.0.5:8786", "tls://farm-01.studio:8786",
                                     "ws://[::1]:8786", "wss://host.example:443", "inproc://10.0.0.5/123/1"])
def test_scheduler_address_shapes_dask_accepts(address):
    assert batch.check_scheduler_address(address) == address


def test_malformed_scheduler_is_one_line_without_a_traceback(tmp_path, inputs):
    pytest.importorskip("distributed", reason="the distributed extra is not installed")
    good, _, _ = inputs
    # The timeout is the hang guard; that no client is made for a malformed address (which took the client's
    # whole timeout and more) is test_malformed_scheduler_address_is_refused_before_connecting's.
    proc = subprocess.run([sys.executable, "-m", "quatanim", "resample", str(good[0]), "--output-dir",
                           str(tmp_path / "out"), "--scheduler", "bogus address"],
                          capture_output=True, text=True, timeout=STOP_DEADLINE)
    assert proc.returncode in (1, 2)  # 2 once the CLI maps `scheduler` to --scheduler
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("quatanim: error: ") and "'bogus address'" in lines[0]
    assert "scheduler" in lines[0]
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_dask_reduce_equals_local_reduce(tmp_path, inputs, cluster):
    good, _, _ = inputs
    dense = tmp_path / "dense"
    assert run("resample", *good, "--output-dir", dense, "--step", "0.25", "--method", "squad").exit_code == 0
    sources = sorted(dense.iterdir())
    local = run("reduce", *sources, "--output-dir", tmp_path / "local", "--jobs", "2", "--max-angle", "0.1")
    dask = run("reduce", *sources, "--output-dir", tmp_path / "dask", "--max-angle", "0.1",
               "--scheduler", cluster.scheduler_address, "--report", tmp_path / "r.jsonl")
    assert local.exit_code == dask.exit_code == 0, dask.output
    for path in sources:
        assert (tmp_path / "dask" / path.name).read_bytes() == (tmp_path / "local" / path.name).read_bytes()
    lines = [json.loads(line) for line in (tmp_path / "r.jsonl").read_text().splitlines()]
    assert [line["status"] for line in lines] == ["ok"] * len(sources)
    assert all(line["samples"] < line["keys"] for line in lines)


def test_a_failing_cluster_is_one_scheduler_error(monkeypatch):
    """A scheduler that cannot take quatanim's tasks (another environment) is one clear error, not an internal one."""
    pytest.importorskip("distributed", reason="the distributed extra is not installed")

    class BrokenClient:
        def map(self, *args, **kwargs):
            raise RuntimeError("Error during deserialization of the task graph")

        def cancel(self, futures):
            pass

        def close(self):
            pass

    monkeypatch.setattr(batch, "_connect", lambda address, timeout: BrokenClient())
    with pytest.raises(batch.SchedulerError, match=r"the Dask cluster at tcp://h:1 failed \(RuntimeError: Error "
                                                   r"during deserialization.*installed, at the same version"):
        batch.run_dask(pipeline.resample_file, [batch.Task("a.json", "b.json")], pipeline.Settings(), "tcp://h:1")


def test_a_dask_task_that_kills_its_worker_fails_only_its_input(tmp_path, inputs):
    """Dask gives up on an input that kills its worker (here at once: no retries allowed); the others go on.

    One task per worker at a time (saturation 1): Dask also counts a death against a task merely queued on
    the dying worker, which would make a neighbour fail with it.
    """
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")
    import dask

    good, _, _ = inputs
    pairs = pipeline.batch_outputs(map(str, good), str(tmp_path / "out"), None)
    tasks = [batch.Task(source, target) for source, target in pairs]
    config = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    with dask.config.set(config), distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50) as local:
        outcomes = batch.run_dask(die_on_shot2, tasks, pipeline.Settings(), local.scheduler_address)
    assert [o.status for o in outcomes] == ["ok", "ok", "failed", "ok", "ok"]
    assert outcomes[2].message.startswith(f"{good[2]}: the Dask task failed (KilledWorker: ")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["shot0.json", "shot1.json", "shot3.json",
                                                                    "shot4.json"]
    assert leftovers(tmp_path) == []


class _Done:
    """A finished or failed future, as ``distributed.as_completed`` yields them."""

    def __init__(self, key, status, value):
        self.key, self.status, self._value = key, status, value

    def result(self):
        if isinstance(self._value, BaseException):
            raise self._value
        return self._value


class _LosingClient:
    """A client whose batch gather fails, as when a worker holding one of the results has just died."""

    def __init__(self):
        self.gathers = []

    def gather(self, futures):
        self.gathers.append([future.key for future in futures])
        raise OSError("the worker holding 'b' is gone")


def test_a_failed_batch_gather_falls_back_to_each_future():
    pytest.importorskip("distributed", reason="the distributed extra is not installed")
    a = batch.Outcome("a.json", "out/a.json", "ok", tracks=1)
    lost = RuntimeError("the task was lost")
    client = _LosingClient()
    pairs = batch._gather_outcomes(client, [_Done("a", "finished", a), _Done("b", "finished", lost),
                                            _Done("c", "error", lost)])
    assert client.gathers == [["a", "b"]]  # one gather for the finished ones, none for the failed one
    assert pairs == [("a", a), ("b", lost), ("c", lost)]


class _Client:
    def __init__(self):
        self.gathers = []

    def gather(self, futures):
        self.gathers.append([future.key for future in futures])
        return [future._value for future in futures]


class _Unasked(_Done):
    def result(self):
        raise AssertionError("a result was asked for on its own, outside the batch's gather")


def test_a_batch_of_outcomes_is_one_gather():
    pytest.importorskip("distributed", reason="the distributed extra is not installed")
    outcomes = [batch.Outcome(f"{k}.json", f"out/{k}.json", "ok", tracks=k) for k in range(4)]
    client = _Client()
    pairs = batch._gather_outcomes(client, [_Unasked(str(k), "finished", o) for k, o in enumerate(outcomes)])
    assert client.gathers == [["0", "1", "2", "3"]]
    assert pairs == [(str(k), o) for k, o in enumerate(outcomes)]


def test_batches_in_two_threads_keep_their_own_folder_syncs(tmp_path, monkeypatch):
    """Overlapping batches (A enters, B enters, A leaves, B leaves) neither mix their folders nor leave
    folder syncs deferred for the rest of the process."""
    import threading

    from quatanim.io import atomic

    synced: list[str] = []
    monkeypatch.setattr(atomic, "_fsync_directory", synced.append)
    entered, a_left = threading.Event(), threading.Event()
    seen: dict[str, set[str]] = {}

    def batch_b():
        with atomic.deferred_directory_sync() as folders:
            entered.set()
            a_left.wait(10)
            write_empty(tmp_path / "b" / "out.txt")
        seen["b"] = set(folders)

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    other = threading.Thread(target=batch_b)
    with atomic.deferred_directory_sync() as folders:
        other.start()
        entered.wait(10)
        write_empty(tmp_path / "a" / "out.txt")
    seen["a"] = set(folders)
    a_left.set()
    other.join(10)
    assert seen == {"a": {str(tmp_path / "a")}, "b": {str(tmp_path / "b")}}
    synced.clear()
    write_empty(tmp_path / "a" / "later.txt")  # no batch: synced at once
    assert synced == [str(tmp_path / "a")]


def commit_kills_on_shot5(source, target, settings):
    """The worker dies in the commit (the rename) of shot5's output, while it works on the inputs after it."""

    def deadly(temp, path, directory, deferred):
        time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGKILL)

    return resample_committing_with(deadly if os.path.basename(source) == "shot5.json" else None, source, target,
                                    settings)


def test_a_death_in_a_commit_fails_only_its_own_input(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    good = [shot(folder / f"shot{k}.json", k) for k in range(40)]
    tasks = [batch.Task(s, t) for s, t in pipeline.batch_outputs(map(str, good), str(tmp_path / "out"), None)]
    outcomes = batch.run_local(commit_kills_on_shot5, tasks, pipeline.Settings(), jobs=2)
    failed = {os.path.basename(o.input) for o in outcomes if o.status != "ok"}
    assert failed == {"shot5.json"}, [o.message for o in outcomes if o.status != "ok"]
    assert "shot5.json: the worker process died while working on this input" in outcomes[5].message
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(f"shot{k}.json" for k in range(40)
                                                                           if k != 5)
    assert leftovers(tmp_path) == []


# --- warnings from the workers -------------------------------------------------------------------


def warn_on_shot1(source, target, settings):
    """A job that warns on one input (as a reader or writer would), from whichever process runs it."""
    if source.endswith("shot1.json"):
        warnings.warn("the end pose is left out", UserWarning, stacklevel=1)
    return pipeline.resample_file(source, target, settings)


@pytest.mark.parametrize("jobs", [1, 2], ids=["in this process", "in worker processes"])
def test_a_jobs_warnings_reach_the_caller_naming_the_input(tmp_path, inputs, jobs):
    good, _, _ = inputs
    pairs = pipeline.batch_outputs(map(str, good), str(tmp_path / "out"), None)
    tasks = [batch.Task(source, target) for source, target in pairs]
    with pytest.warns(batch.InputWarning) as caught:
        outcomes = batch.run_local(warn_on_shot1, tasks, pipeline.Settings(), jobs=jobs)
    assert [str(w.message) for w in caught] == [f"{good[1]}: the end pose is left out"]
    assert [o.warnings for o in outcomes] == [(), (f"{good[1]}: the end pose is left out",), (), (), ()]


def test_cli_warnings_are_the_same_lines_with_or_without_worker_processes(tmp_path):
    from helpers import shared_asset

    clip = shared_asset("bvh", "cmu_002_01.bvh").read_bytes()  # at 7 fps its end falls between two frames
    clips = [tmp_path / "a.bvh", tmp_path / "b.bvh"]
    for path in clips:
        path.write_bytes(clip)
    stderr = {}
    for jobs in ("1", "2"):
        result = CliRunner().invoke(main, ["resample", *map(str, clips), "--output-dir", str(tmp_path / jobs),
                                           "--fps", "7", "--jobs", jobs, "--quiet"])
        assert result.exit_code == 0, result.output
        stderr[jobs] = result.output
    # Workers report as they finish, so the order of the lines may differ; the lines may not.
    lines = sorted(stderr["2"].splitlines())
    assert [line.split(": the clip ends at")[0] for line in lines] == [f"quatanim: warning: {p}" for p in clips]
    assert "--end" in lines[0] and "`end`" not in lines[0]
    assert sorted(stderr["1"].splitlines()) == lines
