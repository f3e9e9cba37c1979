"""Reading untrusted USD in a child process, so that a crash inside USD cannot kill quatanim.

USD is C++: a hostile file (10^5 nested prims, for one) can crash it with
SIGSEGV, which no ``try`` catches. :func:`run_isolated` runs the reader in a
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

Set ``QUATANIM_USD_ISOLATION=0`` to read in-process (for debugging).
"""

from __future__ import annotations

import os
import signal
import sys
import warnings
from collections.abc import Callable
from typing import Any

from ...errors import InvalidDataError, Location, QuatanimError

__all__ = ["isolation_enabled", "run_isolated"]

_PRELOAD = ["quatanim.io.usd.reading", "pxr.Usd", "pxr.UsdGeom", "pxr.UsdSkel", "pxr.UsdUtils", "pxr.Sdf"]


def isolation_enabled() -> bool:
    """Whether USD reads run in a child (not possible from a daemonic process, which cannot have children)."""
    import multiprocessing

    if os.environ.get("QUATANIM_USD_ISOLATION", "1") == "0":
        return False
    return not multiprocessing.current_process().daemon


def _child(connection, function: Callable[..., Any], args: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt means
    for name in ("SIGTERM", "SIGHUP"):  # not the parent's handlers (they clean up the parent's files)
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            outcome: tuple = ("ok", function(*args))
        except QuatanimError as exc:
            outcome = ("error", type(exc), exc.message, exc.location)
        except MemoryError:
            outcome = ("memory",)
        except Exception as exc:  # reported by the parent as an internal error
            outcome = ("internal", type(exc).__name__, " ".join(str(exc).split()))
    connection.send((outcome, [(str(w.message), w.category) for w in caught]))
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


def run_isolated(function: Callable[..., Any], args: tuple, display: str) -> Any:
    """``function(*args)`` in a child process; its result, errors and warnings as if run here.

    Raises
    ------
    InvalidDataError
        ``USD crashed while reading this file`` when the child dies (a signal,
        or an exit without an answer), naming `display`.
    """
    context = _context()
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(target=_child, args=(sender, function, args), daemon=True)
    process.start()
    sender.close()
    message = None
    try:
        message = _wait(receiver, process)
    finally:
        receiver.close()
        if message is None and process.is_alive():  # interrupted while waiting: end the child, don't await it
            process.kill()
        process.join()
    if message is None:
        raise InvalidDataError("USD crashed while reading this file", Location(path=display))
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

