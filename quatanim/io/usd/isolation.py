"""Running USD in a child process, so that a crash inside USD cannot kill quatanim.

USD is C++: a hostile file (10^5 nested prims, for one) can crash it with
SIGSEGV, which no ``try`` catches. :func:`run_isolated` runs the reader (and
the writer, which reopens the input or builds prims from track names) in a
child process and gets the picklable Animation back through a pipe. The
child is a plain fork while this process has not imported pxr (the cheapest
way), else a fork of a ``multiprocessing`` fork server that preloads numpy and
pxr (started once per process; each read then costs a fork). If the child dies instead, the parent
raises ``InvalidDataError("USD crashed while reading this file")``.

Everything the child says comes back through the pipe: the result, a
:class:`QuatanimError` (type, message and location), and the warnings it
raised, which the parent raises again. The child's own stdout and stderr go to
``/dev/null``: nothing USD prints can reach the user's terminal or a ``-o -``
stream.

The reader runs in a thread with a 512 MiB stack (``QUATANIM_USD_STACK_MB``):
USD's parser and composition recurse once per nesting level of prims.

Set ``QUATANIM_USD_ISOLATION=0`` to read in-process (for debugging).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable
from typing import Any

from ...errors import InvalidDataError, Location, QuatanimError

__all__ = ["isolation_enabled", "run_isolated"]

#: Stack of the thread that reads in the child, MiB (``QUATANIM_USD_STACK_MB`` overrides it).
_STACK_MB = 512
#: The signals quatanim turns into exceptions (SIGINT: KeyboardInterrupt; SIGTERM, SIGHUP: atomic.Terminated).
_HELD = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
_PRELOAD = ["quatanim.io.usd.reading", "pxr.Usd", "pxr.UsdGeom", "pxr.UsdSkel", "pxr.UsdUtils", "pxr.Sdf"]


def isolation_enabled() -> bool:
    """Whether USD reads run in a child (not possible from a daemonic process, which cannot have children)."""
    import multiprocessing

    if os.environ.get("QUATANIM_USD_ISOLATION", "1") == "0":
        return False
    return not multiprocessing.current_process().daemon


def _stack_bytes() -> int:
    try:
        megabytes = int(os.environ.get("QUATANIM_USD_STACK_MB", _STACK_MB))
    except ValueError:
        megabytes = _STACK_MB
    return max(megabytes, 1) * 1024 * 1024


def _call(function: Callable[..., Any], args: tuple) -> tuple:
    try:
        return ("ok", function(*args))
    except QuatanimError as exc:
        return ("error", type(exc), exc.message, exc.location)
    except MemoryError:
        return ("memory",)
    except Exception as exc:  # reported by the parent as an internal error
        return ("internal", type(exc).__name__, " ".join(str(exc).split()))


def _die_with_parent(parent: int | None) -> None:
    """Linux: be killed when the parent dies, so that a killed quatanim leaves no child writing its files.

    A fork server's child has the server as its parent; the server ends when quatanim does.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if parent is not None and os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _child(connection, function: Callable[..., Any], args: tuple, stack_bytes: int, parent: int | None) -> None:
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt means
    for name in ("SIGTERM", "SIGHUP"):  # not the parent's handlers (they clean up the parent's files)
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)
    if hasattr(signal, "pthread_sigmask"):  # a plain fork inherits the mask the parent holds while forking
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    result: dict[str, tuple] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # USD's parser and composition recurse once per nesting level: a large stack (reserved, touched only
        # as deep as the file goes) reads 10^5 nested prims that overflow the default 8 MiB.
        threading.stack_size(stack_bytes)
        worker = threading.Thread(target=lambda: result.update(outcome=_call(function, args)))
        worker.start()
        worker.join()
    connection.send((result["outcome"], [(str(w.message), w.category) for w in caught]))
    connection.close()


def _context():
    """A plain fork while this process has not loaded USD (nothing of USD's to copy), else the fork server.

    USD starts thread pools when it opens a stage, and a fork copies a process
    with its locks but not its threads; the fork server is a fresh process that
    preloads pxr without ever opening a stage.
    """
    import multiprocessing

    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and not any(name == "pxr" or name.startswith("pxr.") for name in sys.modules):
        return multiprocessing.get_context("fork")
    if "forkserver" in methods:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(_PRELOAD)
        return context
    return multiprocessing.get_context("spawn")


def _wait(receiver, process):
    """The child's message, or None if it died without sending one."""
    while True:
        if receiver.poll(0.05):
            try:
                return receiver.recv()
            except EOFError:
                return None
        if not process.is_alive():
            if receiver.poll(0):
                try:
                    return receiver.recv()
                except EOFError:
                    return None
            return None


def _hold_signals() -> set | None:
    """Block quatanim's signals while the child is forked; the previous mask (None where this cannot be done).

    During ``os.fork`` Python runs its at-fork hooks (logging's lock release), and a signal handled there
    raises its exception inside a hook, which Python reports as ignored: the signal would be lost and the
    run go on to the end. Held, the signal is raised when it is released, after the fork.
    """
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)


def _release_signals(held: set | None) -> None:
    if held is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


def run_isolated(function: Callable[..., Any], args: tuple, display: str, action: str = "reading") -> Any:
    """``function(*args)`` in a child process; its result, errors and warnings as if run here.

    Raises
    ------
    InvalidDataError
        ``USD crashed while <action> this file`` when the child dies (a signal,
        or an exit without an answer), naming `display`.
    """
    context = _context()
    receiver, sender = context.Pipe(duplex=False)
    # The stack size is read here: a fork server's children see the server's environment, not ours.
    parent = os.getpid() if context.get_start_method() == "fork" else None
    process = context.Process(target=_child, args=(sender, function, args, _stack_bytes(), parent), daemon=True)
    held = _hold_signals()
    try:
        process.start()
    except BaseException:
        _release_signals(held)
        raise
    sender.close()
    message = None
    try:
        _release_signals(held)  # a signal that came while forking is raised here, where the child is ended
        message = _wait(receiver, process)
    finally:
        receiver.close()
        if message is None and process.is_alive():  # interrupted while waiting: end the child, don't await it
            process.kill()
        process.join()
    if message is None:
        raise InvalidDataError(f"USD crashed while {action} this file", Location(path=display))
    outcome, raised = message
    for text, category in raised:
        warnings.warn(text, category, stacklevel=3)
    kind = outcome[0]
    if kind == "ok":
        return outcome[1]
    if kind == "error":
        raise outcome[1](outcome[2], outcome[3])
    if kind == "memory":
        raise MemoryError
    raise RuntimeError(f"{outcome[1]} in the USD reader: {outcome[2]}")

