"""Many inputs, one command: a local pool of workers, a Dask cluster, farm shards and a per-input report.

A batch is a list of :class:`Task` (input and output paths) and one *job*, a picklable
module-level function ``job(input, output, settings) -> Summary`` such as
:func:`quatanim.pipeline.resample_file`. Every input gets an :class:`Outcome`; a
failing input never stops the others.

Executors
---------
:func:`run_local`
    ``jobs`` worker processes started once for the whole batch (spawned: USD's
    thread pools do not survive a fork). Each worker holds a few tasks ahead,
    commits each output (fsync, rename) on a background thread while it works
    on the next input, and reports outcomes in order, once their outputs are in
    place. It announces each start made while earlier outputs are still being
    committed, so a worker that dies (a crash inside a native library, the OOM
    killer) is reported against the input it was working on; a fresh worker
    takes its place and runs the inputs it held again.
:func:`run_dask`
    Each input is one task on an existing Dask ``distributed`` cluster (the
    ``quatanim[distributed]`` extra). Paths must be visible to the workers.

Interruption (Ctrl-C, SIGTERM, SIGHUP) ends the workers: they remove their
temporary files on the way out (outputs are written atomically), and whatever
remains of an in-flight output's temporary file is removed by the parent. The
outcomes of the outputs already renamed into place still reach the caller's
``on_done`` before the signal's exception does, so a report made from them
holds every output the batch committed (:func:`unfinished` names the rest).
"""

from __future__ import annotations

import collections
import contextlib
import glob
import os
import re
import signal
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

from .errors import Location, OptionError, OutputError, QuatanimError

__all__ = [
    "InputWarning",
    "Interrupted",
    "Outcome",
    "SchedulerError",
    "Summary",
    "Task",
    "check_scheduler_address",
    "parse_shard",
    "run_dask",
    "run_local",
    "select_shard",
    "unfinished",
    "write_report",
]

#: How long a worker may take to end cleanly after SIGTERM before it is killed.
_GRACE_SECONDS = 1.5


class SchedulerError(QuatanimError):
    """The Dask scheduler cannot be reached, or the ``distributed`` extra is missing."""


class Interrupted(BaseException):  # a signal, like KeyboardInterrupt, not an error
    """SIGTERM or SIGHUP arrived; ``exit_status`` is 128 + the signal number."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.exit_status = 128 + signum


@dataclass(frozen=True)
class Summary:
    """What a job did to one input: counts for the report."""

    status: str = "ok"  # "ok", or "unchanged" when the input had nothing to resample
    tracks: int = 0
    keys: int = 0
    samples: int = 0


@dataclass(frozen=True)
class Task:
    """One input and where its output goes."""

    input: str
    output: str


@dataclass(frozen=True)
class Outcome:
    """The result for one input, as one line of the ``--report`` file."""

    input: str
    output: str
    status: str  # "ok", "unchanged" or "failed"
    message: str | None = None
    tracks: int = 0
    keys: int = 0
    samples: int = 0
    seconds: float = 0.0
    warnings: tuple[str, ...] = ()  # what the job warned of, each naming the input

    @property
    def failed(self) -> bool:
        return self.status == "failed"


class InputWarning(UserWarning):
    """A warning a batch job raised for one input, raised again in the batch's own process, naming the input.

    Workers (processes of the local pool, Dask workers) cannot show a warning the way the caller does; their
    warnings travel in the :class:`Outcome` and are raised again where the outcome arrives.
    """


def _warn_again(outcome: Outcome) -> None:
    for text in outcome.warnings:
        warnings.warn(text, InputWarning, stacklevel=2)


Job = Callable[[str, str, Any], Summary | None]
OnDone = Callable[[Outcome], None]


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _failure_message(task: Task, exc: BaseException) -> str:
    """One line naming the input: our errors as they are, anything else as an internal error."""
    from .timegrid import GridError  # not a QuatanimError on every branch yet

    if isinstance(exc, MemoryError):
        return f"{task.input}: out of memory"
    if not isinstance(exc, (QuatanimError, GridError)):
        return f"{task.input}: internal error ({type(exc).__name__}: {_one_line(exc)})"
    text = _one_line(exc)
    return text if text.startswith(task.input) else f"{task.input}: {text}"


def run_one(job: Job, task: Task, settings: Any) -> Outcome:
    """Run `job` on one task; every failure becomes a ``failed`` Outcome naming the input."""
    began = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            summary = job(task.input, task.output, settings) or Summary()
        except Exception as exc:  # one bad input must not stop the others
            return Outcome(task.input, task.output, "failed", _failure_message(task, exc),
                           seconds=time.perf_counter() - began, warnings=_warned(task, caught))
    return Outcome(task.input, task.output, summary.status, None, summary.tracks, summary.keys, summary.samples,
                   time.perf_counter() - began, _warned(task, caught))


def _warned(task: Task, caught: list[warnings.WarningMessage]) -> tuple[str, ...]:
    """The messages of `caught`, each naming the input (once: many already do)."""
    names = (task.input, os.path.abspath(task.input))
    texts = (_one_line(w.message) for w in caught)
    return tuple(text if any(name in text for name in names) else f"{task.input}: {text}" for text in texts)


# --- shards and reports -------------------------------------------------------------------------


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` as ``(I, N)`` with ``0 <= I < N``.

    Raises
    ------
    OptionError
        Naming the ``shard`` parameter.
    """
    index_text, _, count_text = text.partition("/")
    try:
        index, count = int(index_text), int(count_text)
    except ValueError:
        raise OptionError(f"expected I/N such as 0/4, got {text!r}", "shard") from None
    if count < 1 or not 0 <= index < count:
        raise OptionError(f"expected I/N with 0 <= I < N, got {text!r}", "shard")
    return index, count


def select_shard(inputs: Sequence[str], index: int, count: int) -> list[str]:
    """The inputs whose position in the sorted input list, modulo `count`, is `index`.

    Every one of the `count` shards of the same command line gets a disjoint
    part, and together they cover every input exactly once.
    """
    return sorted(inputs)[index::count]


def _report_line(outcome: Outcome) -> dict[str, Any]:
    """The report's fields (issue 19's, fixed): the warnings went to stderr as they came."""
    line = asdict(outcome)
    del line["warnings"]
    return line


def write_report(path: str, outcomes: Sequence[Outcome]) -> None:
    """One JSON object per input and line, written atomically (``-`` writes to stdout)."""
    import json
    import sys

    from .io.atomic import atomic_path

    text = "".join(json.dumps(_report_line(o), ensure_ascii=False) + "\n" for o in outcomes)
    if path == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    try:
        with atomic_path(path) as temp, open(temp, "w", encoding="utf-8") as handle:
            handle.write(text)
    except OSError as exc:
        raise OutputError(f"cannot write the report: {exc.strerror or exc}", Location(path=path)) from None


# --- signals ------------------------------------------------------------------------------------


class _Gate:
    """This process's handler for SIGINT, SIGTERM and SIGHUP during a batch: it raises, unless held.

    An outcome is lost to the report if the signal lands between an output's
    rename and the outcome's arrival in the parent's list (or between a task
    sent to a worker and its entry among that worker's tasks). Those short
    steps run *held*: the signal waits for the end of the step, and is raised
    there. `hold_if` also holds it while the current input's output is being
    committed and its outcome not yet recorded, however that step is reached.

    Once a signal is raised the gate is *stopped*: later signals are ignored,
    so that a second Ctrl-C, or a SIGTERM sent both to a process group and by
    the parent to its workers, cannot cut the clean-up short (the workers left
    running, their outcomes unread, temporaries left). The clean-up is bounded
    (a worker's grace period), so ignoring them cannot hang.
    """

    def __init__(self) -> None:
        self.holds = 0
        self.pending: int | None = None
        self.hold_if: Callable[[], bool] | None = None
        self.stopped = False

    def handler(self, signum: int, frame: object) -> None:
        if self.stopped:
            return
        if self.holds or (self.hold_if is not None and self.hold_if()):
            self.pending = self.pending or signum
            return
        self.raise_for(signum)

    def raise_for(self, signum: int) -> None:
        self.stopped = True
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Interrupted(signum)

    def reset(self) -> None:
        """Forget a held or raised signal: the batch that saw it is over."""
        self.pending = None
        self.stopped = False

    @contextlib.contextmanager
    def held(self, discard: bool = False) -> Iterator[None]:
        """A signal during the block is raised at its end; with `discard`, forgotten (a batch that was
        stopped cleans up: once stopped is enough)."""
        self.holds += 1
        try:
            yield
        finally:
            self.holds -= 1
            if discard and not self.holds:
                self.pending = None
        if not self.holds and self.pending is not None:
            signum, self.pending = self.pending, None
            self.raise_for(signum)

    @contextlib.contextmanager
    def holding_while(self, pending: Callable[[], bool]) -> Iterator[None]:
        """Hold signals whenever `pending()` is true (in the main thread only: handlers are per process)."""
        if not _main_thread():
            yield
            return
        previous, self.hold_if = self.hold_if, pending
        try:
            yield
        finally:
            self.hold_if = previous


_GATE = _Gate()


@contextlib.contextmanager
def _signals_raise() -> Any:
    """SIGTERM and SIGHUP raise :class:`Interrupted`, and Ctrl-C KeyboardInterrupt, in the main thread, through
    :data:`_GATE`, while the batch runs. A SIGINT that was ignored (``nohup``, a background job) stays ignored."""
    if not _main_thread():  # leave the process's handlers, and the gate of its main thread's batch, alone
        yield
        return
    previous = {}
    _GATE.reset()
    try:
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            if signum != signal.SIGINT or signal.getsignal(signum) is signal.default_int_handler:
                previous[signum] = signal.signal(signum, _GATE.handler)
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        _GATE.reset()  # held when the batch stopped for another reason: not this caller's signal


def unfinished(tasks: Sequence[Task], outcomes: Sequence[Outcome], exc: BaseException) -> list[Outcome]:
    """Every task's outcome in task order, for the report of a batch stopped by `exc`.

    The inputs without an outcome are ``failed``, with a message saying that
    they were not finished: their outputs were not replaced, unless the batch
    lost a worker (SIGKILL after its grace period) in the middle of a commit.
    """
    if isinstance(exc, KeyboardInterrupt):
        why = "the batch was interrupted by SIGINT"
    elif isinstance(exc, Interrupted):
        why = f"the batch was interrupted by {signal.Signals(exc.signum).name}"
    else:
        why = f"the batch stopped ({type(exc).__name__})"
    done = {(o.input, o.output): o for o in outcomes}
    return [done.get((t.input, t.output)) or Outcome(t.input, t.output, "failed", f"{t.input}: not finished: {why}")
            for t in tasks]


def _remove_temporaries(outputs: Sequence[str]) -> None:
    """Remove what :func:`quatanim.io.atomic.atomic_path` may have left for these outputs."""
    from .io.atomic import temporaries_of

    for output in outputs:
        for leftover in glob.glob(temporaries_of(output)):
            with contextlib.suppress(OSError):
                os.unlink(leftover)


# --- the local pool -----------------------------------------------------------------------------


#: Sent by a worker when it starts a task while outcomes of earlier ones still wait for their commits.
_STARTED = "started"
#: Outputs a worker may have waiting for their fsync and rename while it works on the next input.
_IN_FLIGHT = 4


def _worker_main(conn: Any, job: Job, settings: Any) -> None:
    from .io.atomic import background_commits, deferred_directory_sync

    waiting: collections.deque[tuple[Task, Outcome, list[Any]]] = collections.deque()
    try:
        # Ctrl-C reaches every process in the terminal's group: only the parent reacts to it.
        # SIGTERM unwinds through the atomic writer, which removes its temporary file. Installed inside the
        # try: a SIGTERM between the two would raise where nothing catches it (a traceback from the worker).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, _GATE.handler)
        signal.signal(signal.SIGHUP, _GATE.handler)
        # Output folders are synced once, when the worker ends, and again by the parent (see run_local);
        # outputs are committed in the background while the next input is worked on.
        with deferred_directory_sync(), background_commits(_IN_FLIGHT) as commits, \
                _GATE.holding_while(commits.pending):
            while True:
                # An outcome is sent once its output is in place. Wait for the oldest when no task is
                # queued (the parent sends more on outcomes) or too many outputs are in flight.
                while waiting and (all(c.done() for c in waiting[0][2]) or len(waiting) >= _IN_FLIGHT
                                   or not conn.poll()):
                    with _GATE.held():  # sent, then forgotten: a signal in between must not lose it
                        conn.send(_committed(*waiting[0]))
                        waiting.popleft()
                task = conn.recv()
                if task is None:
                    return
                if waiting:
                    conn.send(_STARTED)  # so that a death during this task is pinned to it
                outcome = run_one(job, task, settings)
                with _GATE.held():  # its output may be committed already: it must be among the waiting
                    waiting.append((task, outcome, commits.take()))
    except Interrupted:
        # Leaving the block waited for the commits under way and dropped those not started: send the outcomes
        # of the outputs now in place, which the parent reads after this process ends. The gate, stopped,
        # ignores a second SIGTERM meanwhile.
        with contextlib.suppress(OSError):
            for task, outcome, commits_of_task in waiting:
                if any(commit.cancelled() for commit in commits_of_task):
                    break  # commits start in order: none after it ran either
                conn.send(_committed(task, outcome, commits_of_task))
    except (EOFError, BrokenPipeError):
        return


def _committed(task: Task, outcome: Outcome, commits: list[Any]) -> Outcome:
    """`outcome` once its outputs' commits are done: failed, naming the input, if one of them failed."""
    for commit in commits:
        try:
            commit.result()
        except Exception as exc:  # an OutputError naming the output; anything else is ours
            if not outcome.failed:
                outcome = replace(outcome, status="failed", tracks=0, keys=0, samples=0,
                                  message=_failure_message(task, exc))
    return outcome


def _death_message(task: Task, exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            how = f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"killed by signal {-exitcode}"
    else:
        how = f"exit status {exitcode}"
    return f"{task.input}: the worker process died while working on this input ({how})"


#: Tasks a worker holds at once, at most. The next ones wait in its pipe, so that it starts them as soon as
#: it is done with one, without waiting for the parent (which shares the cores with the workers) to run.
_AHEAD = _IN_FLIGHT + 2
_WAKE_SECONDS = 0.25


class _Pool:
    """Worker processes fed through pipes; each works through its tasks in order, one outcome per task."""

    def __init__(self, job: Job, settings: Any):
        import multiprocessing

        self._context = multiprocessing.get_context("spawn")
        self._job, self._settings = job, settings
        self.workers: list[tuple[Any, Any]] = []  # (process, parent end of the pipe)
        # Tasks a worker held when it died without being blamed: one of them may have killed it in its
        # commit, which overlaps the next task. Each runs alone, so that another death is pinned to it.
        self.suspects: set[int] = set()

    def start(self, size: int) -> None:
        while len(self.workers) < size:
            self.workers.append(self._start())

    def _start(self) -> tuple[Any, Any]:
        parent_end, child_end = self._context.Pipe()
        # Not daemonic: a worker may need children of its own (USD reads run in a child process). A worker
        # whose parent dies sees its pipe close and ends.
        process = self._context.Process(target=_worker_main, args=(child_end, self._job, self._settings))
        # Started with SIGINT ignored, so that a Ctrl-C during a worker's start-up cannot print a traceback
        # (Python keeps an inherited SIG_IGN for SIGINT).
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
        try:
            process.start()
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        child_end.close()
        return process, parent_end

    def replace(self, slot: int) -> None:
        process, conn = self.workers[slot]
        conn.close()
        process.join(0)
        self.workers[slot] = self._start()

    def close(self) -> None:
        for _, conn in self.workers:
            with contextlib.suppress(OSError, BrokenPipeError):
                conn.send(None)
        for process, conn in self.workers:
            process.join()
            conn.close()

    def terminate(self) -> None:
        for process, _ in self.workers:
            if process.is_alive():
                process.terminate()
        deadline = time.monotonic() + _GRACE_SECONDS
        for process, _ in self.workers:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join()

    def close_pipes(self) -> None:
        for _, conn in self.workers:
            conn.close()


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def run_local(job: Job, tasks: Sequence[Task], settings: Any, jobs: int = 1,
              on_done: OnDone | None = None) -> list[Outcome]:
    """Run every task, `jobs` at a time; outcomes in task order.

    With ``jobs == 1`` (or a single task) the tasks run in this process.

    Each output is fsynced before its atomic rename, but its folder is fsynced
    once for the whole batch (:func:`quatanim.io.atomic.deferred_directory_sync`),
    before this returns or raises: the renames are durable before the caller
    writes its report or exits. A power loss before then can undo renames the
    batch never reported as durable, never leave a partial output.

    Raises
    ------
    KeyboardInterrupt, Interrupted
        After ending the workers and removing in-flight temporary files.
    """
    from .io.atomic import deferred_directory_sync

    results: dict[int, Outcome] = {}

    with deferred_directory_sync() as folders:

        def finish(index: int, outcome: Outcome) -> None:
            results[index] = outcome
            if not outcome.failed:  # also written by a worker that may die before it syncs its folders
                folders.add(os.path.dirname(os.path.realpath(outcome.output)))
            _warn_again(outcome)
            if on_done is not None:
                on_done(outcome)

        with _signals_raise():
            if jobs <= 1 or len(tasks) <= 1:
                _run_here(job, tasks, settings, finish)
            else:
                _run_pool(job, tasks, settings, min(jobs, len(tasks)), finish)
    return [results[index] for index in range(len(tasks))]


def _run_here(job: Job, tasks: Sequence[Task], settings: Any, finish: Callable[[int, Outcome], None]) -> None:
    """Every task in this process, in order; a signal never falls between an output's rename and its outcome."""
    from .io.atomic import background_commits

    # One commit thread, waited for at once: it only lets the gate see that an output is being committed.
    with background_commits(1) as commits, _GATE.holding_while(commits.pending):
        for index, task in enumerate(tasks):
            try:
                outcome = run_one(job, task, settings)
            except BaseException:
                # A signal raised here found none of this input's commits pending (the gate holds it then),
                # but it may have landed as the writer's `with atomic_path(...)` block ended, before the block's
                # generator resumed: that generator removes the temporary only when it is collected.
                _remove_temporaries([task.output])
                raise
            with _GATE.held():
                finish(index, _committed(task, outcome, commits.take()))


class _Held:
    """A worker's tasks not yet reported, in order, and how many after the first it said it started."""

    def __init__(self) -> None:
        self.tasks: collections.deque[tuple[int, Task]] = collections.deque()
        self.started = 0


def _run_pool(job: Job, tasks: Sequence[Task], settings: Any, size: int,
              finish: Callable[[int, Outcome], None]) -> None:
    from multiprocessing.connection import wait

    pool = _Pool(job, settings)
    pending = collections.deque(enumerate(tasks))
    held = {slot: _Held() for slot in range(size)}
    # Only a long batch of small inputs gains from holding tasks ahead; a short one keeps every worker busy.
    ahead = max(1, min(_AHEAD, len(tasks) // (4 * size)))
    try:
        # A worker started is a worker in the pool (a signal in between would leave it running, unended),
        # and a task sent is a task held (a signal in between would lose its outcome).
        with _GATE.held():
            pool.start(size)
            for _ in range(ahead):  # in turn, so that a short batch is spread over every worker
                for slot in range(size):
                    _hand_out(pool, slot, pending, held[slot], len(held[slot].tasks) + 1)
        while any(h.tasks for h in held.values()):
            by_handle = {}
            for slot, h in held.items():
                if h.tasks:
                    process, conn = pool.workers[slot]
                    by_handle[conn] = by_handle[process.sentinel] = slot
            # Woken now and then: a signal the kernel gave another thread (numpy's BLAS pool) is handled
            # when this thread next runs Python code, not when the next input finishes.
            for slot in {by_handle[handle] for handle in wait(list(by_handle), timeout=_WAKE_SECONDS)}:
                with _GATE.held():  # an outcome read is an outcome recorded
                    _collect(pool, slot, held[slot], pending, finish)
                    _hand_out(pool, slot, pending, held[slot], ahead)
        pool.close()  # a signal while the workers end ends them below (one may not have been told to)
    except BaseException:
        with _GATE.held(discard=True):
            # The workers end after sending the outcomes of the outputs they put in place: record those,
            # so that the report holds every output this batch committed.
            pool.terminate()
            for slot, h in held.items():
                _drain(pool, slot, h, finish)
            pool.close_pipes()
            _remove_temporaries([task.output for h in held.values() for _, task in h.tasks])
        raise


def _drain(pool: _Pool, slot: int, held: _Held, finish: Callable[[int, Outcome], None]) -> None:
    """The outcomes ended worker `slot` sent before it ended, for the tasks it held, in order."""
    conn = pool.workers[slot][1]
    with contextlib.suppress(EOFError, OSError):
        while held.tasks and conn.poll():
            message = conn.recv()
            if message != _STARTED:
                finish(held.tasks.popleft()[0], message)


def _collect(pool: _Pool, slot: int, held: _Held, pending: collections.deque[tuple[int, Task]],
             finish: Callable[[int, Outcome], None]) -> None:
    """Every message worker `slot` has sent; if it died, fail the input it was on and requeue the others."""
    process, conn = pool.workers[slot]
    try:
        while held.tasks and conn.poll():
            message = conn.recv()
            if message == _STARTED:
                held.started += 1
                continue
            held.started = max(0, held.started - 1)  # the next task, started, is now the first
            finish(held.tasks.popleft()[0], message)
        if process.is_alive():
            return
    except (EOFError, OSError):
        pass  # the worker is gone; what it sent before is all read
    process.join(5)
    if held.tasks:
        # Outcomes come in task order and starts are announced: the worker died on the last one it started,
        # or in a commit of one before it; those after it were not started and simply run again.
        tasks = list(held.tasks)
        _remove_temporaries([task.output for _, task in held.tasks])
        started = min(held.started, len(tasks) - 1)
        if started == 0:  # nothing else was committing: the death is its own
            index, task = tasks.pop(0)
            finish(index, Outcome(task.input, task.output, "failed", _death_message(task, process.exitcode)))
        else:  # it, or a commit of an earlier one, killed the worker: each runs again alone, to tell which
            pool.suspects.update(number for number, _ in tasks[:started + 1])
        pending.extendleft(reversed(tasks))  # first in line again
        held.tasks.clear()
    held.started = 0
    pool.replace(slot)


def _hand_out(pool: _Pool, slot: int, pending: collections.deque[tuple[int, Task]], held: _Held,
              limit: int) -> None:
    """Give worker `slot` tasks until it holds `limit` (a worker found dead is replaced first); a suspect alone."""
    while pending and len(held.tasks) < limit:
        if held.tasks and (pending[0][0] in pool.suspects or held.tasks[-1][0] in pool.suspects):
            return
        index, task = pending.popleft()
        try:
            pool.workers[slot][1].send(task)
        except (BrokenPipeError, OSError):
            # It died after its last outcome, holding nothing: nothing to report, a fresh worker takes over.
            pending.appendleft((index, task))
            if held.tasks:
                return  # its death is found, and its tasks requeued, when the pool waits on it
            pool.replace(slot)
            pool.workers[slot][1].send(task)
            pending.popleft()
        held.tasks.append((index, task))


# --- Dask ---------------------------------------------------------------------------------------


#: What Dask accepts as a scheduler address: ``scheme://host:port`` or ``host:port``
#: (IPv6 hosts in brackets); ``inproc://`` addresses name a process-local scheduler.
_SCHEDULER_ADDRESS = re.compile(
    r"(?:(?:tcp|tls|ws|wss)://)?(?:[A-Za-z0-9_.-]+|\[[0-9A-Fa-f:.]+\]):[0-9]{1,5}|inproc://\S+")


def check_scheduler_address(address: str) -> str:
    """`address` if it has the shape of a Dask scheduler address.

    A malformed address is refused here, before ``distributed.Client`` is
    created: the client would spend its whole timeout resolving it and then
    print a traceback from its finalizer.

    Raises
    ------
    OptionError
        Naming the ``scheduler`` parameter.
    """
    match = _SCHEDULER_ADDRESS.fullmatch(address)
    port = address.rpartition(":")[2]
    if match is None or (not address.startswith("inproc://") and not 0 < int(port) < 65536):
        raise OptionError("expected a Dask scheduler address such as tcp://10.0.0.5:8786 or 10.0.0.5:8786, "
                          f"got {address!r}", "scheduler")
    return address


def _connect(address: str, timeout: float) -> Any:
    check_scheduler_address(address)
    try:
        from distributed import Client
    except ImportError:
        raise SchedulerError(
            "scheduling on a Dask cluster needs the distributed extra: pip install \"quatanim[distributed]\""
        ) from None
    client = Client.__new__(Client)  # kept, so that a failed connection can be closed here and not in __del__
    try:
        Client.__init__(client, address, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        _discard(client)
        detail = _one_line(exc) or type(exc).__name__
        raise SchedulerError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s ({detail})") from None
    except BaseException:
        _discard(client)
        raise
    return client


def _discard(client: Any) -> None:
    """Close a half-built Client now, quietly, so that its finalizer has nothing left to do (or print)."""
    with contextlib.suppress(Exception):
        client.close(timeout=1)
    # Client.__del__ closes again, and reports a timeout as "Exception ignored in ...", unless its loop is unset.
    with contextlib.suppress(Exception):
        client._Client__loop = None


def run_dask(job: Job, tasks: Sequence[Task], settings: Any, address: str, on_done: OnDone | None = None,
             timeout: float = 10.0) -> list[Outcome]:
    """Run every task on the Dask cluster at `address`; outcomes in task order.

    Each input is one task (retried by Dask if its worker dies; an input that
    keeps killing workers is reported as failed). Start-up and imports are paid
    once per Dask worker. The tasks go to the scheduler as one graph, and
    finished outcomes come back in batches, one gather for all the tasks that
    finished since the last one, so that the scheduler, the workers' event
    loops and this process exchange a few messages per batch, not per input.
    Each output is fsynced before its rename; the output folders are synced
    once, by every worker, before this returns (see :class:`_DaskTask`).

    Raises
    ------
    OptionError
        `address` is not a scheduler address (naming the ``scheduler`` parameter).
    SchedulerError
        The scheduler cannot be reached within `timeout` seconds, or the extra is missing.
    """
    client = _connect(address, timeout)
    results: dict[int, Outcome] = {}
    pending: dict[Any, Any] = {}  # key -> future not yet gathered: a gathered result is released on the workers
    try:
        with _signals_raise():
            from distributed import as_completed

            folders: set[str] = set()
            futures = client.map(_DaskTask(job, settings), list(tasks), pure=False)
            index_of = {future.key: index for index, future in enumerate(futures)}
            pending.update((future.key, future) for future in futures)
            completed = as_completed(futures, loop=client.loop)
            del futures
            for finished in _batches(completed, _GATHER_INTERVAL):
                for key, value in _gather_outcomes(client, finished):
                    index = index_of[key]
                    if isinstance(value, tuple):
                        results[index], written_in = value
                        folders.update(written_in)
                    else:
                        results[index] = _lost(tasks[index], value)
                    del pending[key]
                    _warn_again(results[index])
                    if on_done is not None:
                        on_done(results[index])
            if folders:  # before the caller writes the report: every worker (one may have died), once
                client.run(_sync_folders, sorted(folders))
    except Exception as exc:
        _cancel(client, pending)
        # The cluster itself failed (typically a scheduler that cannot unpickle quatanim's tasks).
        raise SchedulerError(
            f"the Dask cluster at {address} failed ({type(exc).__name__}: {_one_line(exc)}); quatanim must be "
            "installed, at the same version, on the scheduler and every worker: pip install \"quatanim[distributed]\""
        ) from None
    except BaseException:
        _cancel(client, pending)
        raise
    finally:
        with contextlib.suppress(Exception):
            client.close()
    return [results[index] for index in range(len(tasks))]


class _DaskTask:
    """The task of one input on a Dask worker: `job` with its `settings`, one picklable callable for the batch.

    Its value is the input's :class:`Outcome` and the folders its outputs
    were renamed in, not yet synced: each output is fsynced before its
    rename, as always, but its folder is synced once for the batch, by every
    worker at the end (:func:`_sync_folders`), as ``--jobs`` does, instead of
    after every rename.
    """

    __name__ = "quatanim"  # the prefix of the tasks' keys (dask.utils.funcname), as the dashboard shows them

    def __init__(self, job: Job, settings: Any):
        self.job, self.settings = job, settings

    def __call__(self, task: Task) -> tuple[Outcome, list[str]]:
        from .io.atomic import deferred_directory_sync

        with deferred_directory_sync(sync=False) as folders:
            outcome = run_one(self.job, task, self.settings)
        return outcome, sorted(folders)


def _sync_folders(folders: list[str]) -> None:
    """On a Dask worker: make the renames of the batch durable (a folder of the shared file system, synced
    where it was written)."""
    from .io.atomic import sync_directories

    sync_directories(folders)


def _cancel(client: Any, pending: dict[Any, Any]) -> None:
    with contextlib.suppress(Exception):
        client.cancel(list(pending.values()))


#: At most this many gathers per second: a batch of outcomes arrives in one round trip, and the progress bar
#: still moves ten times a second.
_GATHER_INTERVAL = 0.1


def _batches(completed: Any, interval: float) -> Iterator[list[Any]]:
    """The futures of `completed` (a ``distributed.as_completed``) in lists, at most one list per `interval` s.

    A list holds every future that finished since the last one: while tasks
    finish faster than `interval`, each gather brings many outcomes.
    """
    while not completed.is_empty():
        began = time.monotonic()
        batch = completed.next_batch(block=True)
        time.sleep(max(0.0, began + interval - time.monotonic()))
        yield batch + completed.next_batch(block=False)


def _gather_outcomes(client: Any, futures: Sequence[Any]) -> list[tuple[Any, Any]]:
    """``(key, Outcome or the exception Dask gave for it)`` for these done futures, in one gather if it can.

    Each :meth:`Future.result` would be a round trip through the scheduler to a
    worker; one gather for the batch is one round trip for all of them.
    """
    finished = [future for future in futures if future.status == "finished"]
    try:
        gathered = dict(zip((future.key for future in finished), client.gather(finished), strict=True))
    except Exception:  # a result lost after it finished (its worker died): each future on its own, below
        gathered = {}
    pairs: list[tuple[Any, Any]] = []
    for future in futures:
        if future.key in gathered:
            pairs.append((future.key, gathered[future.key]))
            continue
        try:
            pairs.append((future.key, future.result()))
        except Exception as exc:  # a lost worker, or a task Dask gave up on
            pairs.append((future.key, exc))
    return pairs


def _lost(task: Task, exc: BaseException) -> Outcome:
    return Outcome(task.input, task.output, "failed",
                   f"{task.input}: the Dask task failed ({type(exc).__name__}: {_one_line(exc)})")
