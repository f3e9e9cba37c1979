"""Atomic file replacement: an output is either the old file or the whole new one."""

from __future__ import annotations

import contextlib
import errno
import glob
import os
import re
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator
from types import FrameType
from typing import TYPE_CHECKING

from ..errors import Location, OutputError

if TYPE_CHECKING:  # concurrent.futures only where a batch uses it: not in a single run's start-up
    from concurrent.futures import Future

__all__ = ["Commits", "Terminated", "atomic_path", "background_commits", "deferred_directory_sync",
           "replaced_path", "sync_directories", "temporaries_of"]

# Signals whose default action would kill the process with the temporary file in place.
_FATAL_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


class Terminated(SystemExit):
    """SIGTERM or SIGHUP arrived while an output was being written.

    A ``SystemExit`` with the shell's status for the signal (128 + number), so
    that ``finally`` clauses run (removing the temporary file) and the program
    ends as the signal would have ended it, unless a caller catches it.
    """

    def __init__(self, signum: int):
        super().__init__(128 + signum)
        self.signum = signum
        self.signal_name = signal.Signals(signum).name


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated(signum)


@contextlib.contextmanager
def _terminate_by_exception() -> Iterator[None]:
    """Turn SIGTERM and SIGHUP into :class:`Terminated` while the body runs.

    Only where Python can install handlers (the main thread) and only for
    signals still at their default action: a program that handles them keeps
    its own handler.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for signum in _FATAL_SIGNALS:
        if signal.getsignal(signum) is signal.SIG_DFL:
            previous[signum] = signal.signal(signum, _raise_terminated)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class _Batching(threading.local):
    """This thread's batch state: per thread, so that batches run in threads side by side don't mix."""

    #: Folders whose fsync :func:`deferred_directory_sync` holds back, or None (sync after every rename).
    deferred: set[str] | None = None
    #: Where :func:`atomic_path` hands finished temporaries, or None (commit them before returning).
    commits: Commits | None = None


_batching = _Batching()


@contextlib.contextmanager
def deferred_directory_sync(sync: bool = True) -> Iterator[set[str]]:
    """Within the block, :func:`atomic_path` syncs each output's folder once, at the end, not after every rename.

    Yields the set of folders written in (also synced when the block raises).
    Each output's own data is still fsynced before its rename, so an output
    is always either the old file or the whole new one; only the rename's
    durability waits for the end of the block. A batch uses this and reports
    an input done only after the block (or :func:`sync_directories`) has
    synced its folder, so a power loss in between can undo renames that were
    never reported, and a rerun writes the same bytes.

    With ``sync=False`` the block leaves the folders to its caller, which
    must pass them to :func:`sync_directories` (a Dask task returns them, and
    the client has every worker sync them once at the end of the batch).
    """
    folders: set[str] = set()
    previous, _batching.deferred = _batching.deferred, folders
    try:
        yield folders
    finally:
        _batching.deferred = previous
        if sync:
            sync_directories(folders)


class Commits:
    """The commits (fsync, then rename) that :func:`background_commits` runs on its threads."""

    def __init__(self, threads: int):
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="quatanim-commit", initializer=_main_thread_signals)
        self._new: list[Future[None]] = []
        self._temporaries: dict[Future[None], str] = {}
        self._submitting = False

    def submit(self, temp: str, path: str, directory: str) -> None:
        # From here the output counts as pending, so that a signal handler that asks (a batch's gate) holds
        # the signal: raised between the commit's queueing and its entry below, it would leave the commit
        # unknown to close(), its temporary file behind if cancelled, its output unreported if renamed.
        self._submitting = True
        try:
            # The submitting thread's deferred folders: the commit thread has its own (none).
            future = self._pool.submit(_commit, temp, path, directory, _batching.deferred)
            self._temporaries[future] = temp
            self._new.append(future)
            # Done: renamed, or removed on failure. Cancelled: still there, removed by close().
            future.add_done_callback(lambda done: None if done.cancelled() else self._temporaries.pop(done, None))
        finally:
            self._submitting = False

    def pending(self) -> bool:
        """Whether commits were submitted since the last :meth:`take`, or one is being submitted (an output
        not yet accounted for)."""
        return self._submitting or bool(self._new)

    def take(self) -> list[Future[None]]:
        """The commits submitted since the last call: each one's ``result()`` raises its OutputError."""
        new, self._new = self._new, []
        return new

    def close(self, abandon: bool) -> None:
        """Wait for every commit; with `abandon`, remove the temporaries of those not yet started instead."""
        self._pool.shutdown(wait=True, cancel_futures=abandon)
        for temp in list(self._temporaries.values()):  # cancelled: never renamed
            with contextlib.suppress(OSError):
                os.unlink(temp)


def _main_thread_signals() -> None:
    """Block the signals quatanim handles in this thread, so that the kernel delivers them to the main one.

    Python runs handlers on the main thread only; a signal the kernel handed to a helper thread waits until the
    main thread next runs Python code, which, blocked on a pipe, may be much later.
    """
    import signal

    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGHUP})


@contextlib.contextmanager
def background_commits(threads: int = 4) -> Iterator[Commits]:
    """Within the block, :func:`atomic_path` returns once the temporary file is written; its fsync and
    rename run on one of `threads` threads, so that the next input's work overlaps the wait for the disk.

    The caller must not report an output written until its commit (from
    :meth:`Commits.take`) is done. An output is still either the old file or
    the whole new one: the rename follows the fsync, and a commit that fails
    removes its temporary file. Leaving the block waits for every commit; when
    it raises, commits not yet started are dropped and their temporaries removed.
    """
    commits = Commits(threads)
    previous, _batching.commits = _batching.commits, commits
    abandon = True
    try:
        yield commits
        abandon = False
    finally:
        _batching.commits = previous
        commits.close(abandon)


def _commit(temp: str, path: str, directory: str, deferred: set[str] | None) -> None:
    try:
        fd = os.open(temp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(temp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(temp)
        raise OutputError(f"cannot write: {exc.strerror or exc}", Location(path=path)) from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temp)
        raise
    _synced(directory, deferred)


def _synced(directory: str, deferred: set[str] | None) -> None:
    if deferred is None:
        _fsync_directory(directory)
    else:
        deferred.add(directory)


def sync_directories(folders: Iterable[str]) -> None:
    """fsync each folder once (making the renames in it durable)."""
    for folder in sorted(set(folders)):
        _fsync_directory(folder)


def _fsync_directory(directory: str) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # Some file systems cannot sync directories; the rename is still atomic.
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str, suffix: str | None = None) -> Iterator[str]:
    """Yield a temporary path beside `path`; on success, move it over `path`.

    The temporary file lives in the destination folder (so the final rename
    never crosses file systems), ends in `suffix` (default: `path`'s own; USD
    picks its file format by suffix), is fsynced before the rename, and is
    removed if the body raises, or on SIGINT, SIGTERM or SIGHUP (which then
    raise :class:`Terminated`). Only SIGKILL or a crash can leave a hidden
    ``.name.*.tmp`` file behind, and never a partial file under `path`.
    """
    with _terminate_by_exception():
        yield from _atomic_path(path, suffix)


# The temporary beside an output: ``.<stem>.<random>.tmp<suffix>``, hidden, and with the output's suffix.
_TEMP_NAME = re.compile(r"^\.(?P<stem>.+)\.[^.]+\.tmp(?P<suffix>\.[^.]+)$")


def final_path(path: str) -> str:
    """The output a temporary path of :func:`atomic_path` stands for (any other path: itself)."""
    directory, base = os.path.split(path)
    match = _TEMP_NAME.match(base)
    return os.path.join(directory, match["stem"] + match["suffix"]) if match else path


def replaced_path(path: str) -> str:
    """The file that writing `path` replaces: through a symbolic link, the file it points to (the link stays)."""
    return os.path.realpath(path) if os.path.islink(path) else path


def temporaries_of(path: str) -> str:
    """A glob pattern for the temporaries :func:`atomic_path` may leave for the output `path` when killed.

    An output that is a symbolic link is written beside the file it points to
    (:func:`replaced_path`), in a temporary named after that file but ending
    in the output's own suffix (which picks the format).
    """
    target = replaced_path(path)
    directory = os.path.dirname(os.path.abspath(target))
    stem = os.path.splitext(os.path.basename(target))[0]
    suffix = os.path.splitext(path)[1]
    return os.path.join(glob.escape(directory), f".{glob.escape(stem)}.*.tmp{suffix}")


# As tempfile.mkstemp opens its files: private until the commit gives the output's mode, never through a link.
_CREATE_FLAGS = os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def _create_file(path: str) -> None:
    os.close(os.open(path, _CREATE_FLAGS, 0o600))


def _new_temporary(directory: str, prefix: str, suffix: str) -> str:
    """Create an empty file ``prefix + random + suffix`` in `directory`, as ``tempfile.mkstemp`` does, and
    return its path.

    Unlike mkstemp, the name is known before the file exists: a signal whose
    handler raises as the file is created (mkstemp runs Python code after its
    ``open``) removes the file here, instead of leaving it under a name that
    only mkstemp knew.
    """
    for _ in range(tempfile.TMP_MAX):
        temp = os.path.join(directory, f"{prefix}{os.urandom(6).hex()}{suffix}")
        try:
            _create_file(temp)
        except FileExistsError:
            continue
        except OSError:
            raise
        except BaseException:
            # Raised by a signal handler, after the open or while it waited: the file, if any, is ours
            # (its random name was never handed out).
            with contextlib.suppress(OSError):
                os.unlink(temp)
            raise
        return temp
    raise FileExistsError(errno.EEXIST, "no unused name for a temporary file")


def _atomic_path(path: str, suffix: str | None) -> Iterator[str]:
    directory = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    stem, own_suffix = os.path.splitext(base)
    suffix = own_suffix if suffix is None else suffix
    try:
        temp = _new_temporary(directory, f".{stem}.", f".tmp{suffix}")
    except OSError as exc:
        raise OutputError(f"cannot write in {directory}: {exc.strerror or exc}", Location(path=path)) from None
    try:
        yield temp
        try:
            mode = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            mode = 0o666 & ~_umask()
        os.chmod(temp, mode)
        if _batching.commits is not None:
            _batching.commits.submit(temp, path, directory)  # it owns the temporary file from here
            return
        with open(temp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
        raise
    _synced(directory, _batching.deferred)
