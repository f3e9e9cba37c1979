"""Signals at the exact points where a batch, or the atomic writer it uses, changes state.

Each test sends this process SIGTERM right before or after one call (the handler runs there, at the next
bytecode), instead of at a random moment from outside: what it checks holds however the signal is timed.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys

import pytest

from quatanim import batch, pipeline
from quatanim.io import atomic
from test_batch import leftovers, shot, sigterm_on_call

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals this process")


def sigterm_before_call(count, real, when=lambda *args, **kwargs: True):
    """`real`, which sends this process SIGTERM before its `count`-th call for which `when` holds."""
    calls = []

    def wrapper(*args, **kwargs):
        if when(*args, **kwargs):
            calls.append(args)
            if len(calls) == count:
                os.kill(os.getpid(), signal.SIGTERM)
        return real(*args, **kwargs)

    return wrapper


@pytest.fixture
def no_orphans():
    """Fails a test that leaves worker processes running; ends them, so that the test run cannot hang on them."""
    yield
    orphans = multiprocessing.active_children()
    for process in orphans:
        process.kill()
        process.join()
    assert orphans == [], "worker processes were left running"


def pool_batch(tmp_path, count=12, keys=40):
    folder = tmp_path / "in"
    folder.mkdir()
    inputs = [shot(folder / f"s{k:02d}.json", k, keys=keys) for k in range(count)]
    tasks = [batch.Task(s, t) for s, t in pipeline.batch_outputs(map(str, inputs), str(tmp_path / "out"), None)]
    return tasks


def run_interrupted(tasks, jobs=2, on_done=None):
    done = []
    with pytest.raises(batch.Interrupted):
        batch.run_local(pipeline.resample_file, tasks, pipeline.Settings(step=0.5), jobs=jobs,
                        on_done=on_done(done.append) if on_done else done.append)
    return done


def assert_reported_as_on_disk(tmp_path, done):
    """What the caller was told is done is what is on disk, whole, and nothing else is (no temporary either)."""
    out = tmp_path / "out"
    on_disk = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    assert sorted(os.path.basename(o.output) for o in done) == on_disk
    assert all(o.status == "ok" for o in done)
    assert leftovers(tmp_path) == []


def test_sigterm_as_a_single_outputs_temporary_is_created_leaves_no_temporary(tmp_path, monkeypatch):
    # Raised as the temporary file is created, before its name reaches the writer: tempfile.mkstemp's window.
    source = shot(tmp_path / "in.json", 1)
    monkeypatch.setattr(atomic, "_create_file", sigterm_on_call(1, atomic._create_file))
    with pytest.raises(atomic.Terminated):
        pipeline.resample_file(str(source), str(tmp_path / "out.json"), pipeline.Settings())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.json"]


def test_sigterm_while_the_pool_starts_ends_the_workers_already_started(tmp_path, monkeypatch, no_orphans):
    monkeypatch.setattr(batch._Pool, "_start", sigterm_on_call(1, batch._Pool._start))
    done = run_interrupted(pool_batch(tmp_path))
    assert done == []
    assert_reported_as_on_disk(tmp_path, done)


def test_sigterm_as_the_workers_are_told_to_end_ends_them(tmp_path, monkeypatch, no_orphans):
    # Every output is in place and reported; the signal comes before the workers are sent their last message.
    monkeypatch.setattr(batch._Pool, "close", sigterm_before_call(1, batch._Pool.close))
    tasks = pool_batch(tmp_path)
    done = run_interrupted(tasks)
    assert len(done) == len(tasks)
    assert_reported_as_on_disk(tmp_path, done)


def test_a_second_sigterm_cannot_cut_the_clean_up_of_the_first_short(tmp_path, monkeypatch, no_orphans):
    # The first as the second outcome is recorded; the second as the parent's clean-up begins, before it holds
    # signals: raised there, it once left the workers running and the outcomes they sent unread.
    real_held = batch._GATE.held
    monkeypatch.setattr(batch._GATE, "held", sigterm_before_call(1, real_held, lambda discard=False: discard))
    done = run_interrupted(pool_batch(tmp_path, count=40), on_done=lambda record: sigterm_on_call(2, record))
    assert len(done) >= 2
    assert_reported_as_on_disk(tmp_path, done)


def _arm_sigterm_once_the_workers_handler_is_installed():
    """Run in a worker as its job is unpickled (before the worker's code): SIGTERM right after the worker
    installs its handler for it, the first of its start-up steps that a signal can fall between."""
    real = signal.signal

    def installing(signum, handler):
        previous = real(signum, handler)
        if signum == signal.SIGTERM and handler == batch._GATE.handler:
            signal.signal = real
            os.kill(os.getpid(), signal.SIGTERM)
        return previous

    signal.signal = installing
    return pipeline.resample_file


class SigtermAtWorkerStartUp:
    """A job that is ``resample_file`` in the workers, which get SIGTERM as they start (see above)."""

    def __reduce__(self):
        return _arm_sigterm_once_the_workers_handler_is_installed, ()


def test_sigterm_as_a_worker_installs_its_handlers_is_no_traceback(tmp_path, capfd, no_orphans):
    # As the parent's SIGTERM ending a batch can find a worker still starting: it raised where nothing caught it.
    tasks = pool_batch(tmp_path, count=4)
    outcomes = batch.run_local(SigtermAtWorkerStartUp(), tasks, pipeline.Settings(step=0.5), jobs=2)
    stderr = capfd.readouterr().err
    assert "Traceback" not in stderr, stderr
    assert all("the worker process died while working on this input" in o.message for o in outcomes)
    assert_reported_as_on_disk(tmp_path, [o for o in outcomes if not o.failed])
