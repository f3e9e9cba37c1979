"""USD's own diagnostics, kept off stderr and turned into quatanim's one-line messages.

USD posts warnings and status messages from C++; left alone it prints them on
stderr, several lines each, which would break the one-line error contract.
While a :func:`usd_diagnostics` block runs, a ``UsdUtils.CoalescingDiagnosticDelegate``
receives them instead (a delegate replaces Tf's printing). Python's own
``warnings`` are untouched, so quatanim's warnings still reach the user. USD's
errors arrive as ``Tf.ErrorException`` and become :class:`InvalidDataError`
through :func:`usd_failure`.
"""

from __future__ import annotations

import contextlib
import os
import re
import warnings
from collections.abc import Iterator

from ...errors import InvalidDataError, Location, QuatanimWarning

__all__ = [
    "QuatanimWarning", "UsdWarning", "commentary", "report_usd_warnings", "tf_message",
    "usd_diagnostics", "usd_failure",
]


class UsdWarning(QuatanimWarning):
    """USD itself warned while reading or writing a file (summarized in one line)."""


@contextlib.contextmanager
def usd_diagnostics() -> Iterator[list[str]]:
    """Collect USD's diagnostics (one line each) instead of letting USD print them.

    Yields a list that is filled with the messages when the block ends.
    Blocks may nest: every active delegate receives every message.
    """
    from pxr import UsdUtils

    messages: list[str] = []
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        yield messages
    finally:
        messages.extend(" ".join(commentary(item).split()) for item in delegate.TakeUncoalescedDiagnostics())
        del delegate  # unregisters it


def report_usd_warnings(messages: list[str], display: str) -> None:
    """One :class:`UsdWarning` for everything USD said, or nothing if it said nothing."""
    messages = [m for m in messages if m]
    if not messages:
        return
    more = f" (and {len(messages) - 1} more)" if len(messages) > 1 else ""
    warnings.warn(f"{display}: USD: {_without_path(messages[0], display)}{more}", UsdWarning, stacklevel=2)


_TF_MESSAGE = re.compile(r"Error in '[^']*' at line \d+ in file .*? : '(.*?)'\s*$", re.M | re.S)


def commentary(item) -> str:
    """A Tf diagnostic's (``Tf.Error``, a delegate's item) text, whatever bytes it holds.

    pxr decodes a diagnostic's text as UTF-8 when Python asks for it, and USD quotes the file in
    its parse errors: a file with a byte that is not UTF-8 (``doc = "caf\\xe9"``) would make
    formatting the error raise ``UnicodeDecodeError``. The bytes come with that error: they are
    decoded here with the bad bytes escaped.
    """
    try:
        return str(item.commentary)
    except UnicodeDecodeError as exc:
        raw = exc.object if isinstance(exc.object, bytes) else bytes(exc.object)
        return raw.decode("utf-8", "backslashreplace")
    except Exception:  # a diagnostic without text: its kind still says something
        return str(getattr(item, "errorCodeString", "") or type(item).__name__)


_PARSE_RULE = re.compile(r"parse error matching .*(?= at ')")


def tf_message(exc: BaseException) -> str:
    """The useful sentence inside a ``Tf.ErrorException``, without C++ file names."""
    note = ""
    try:
        text = str(exc)
    except UnicodeDecodeError:  # pxr cannot format its own errors: format them one by one
        text = "\n".join(commentary(error) for error in exc.args)
        note = " (the file has bytes that are not UTF-8)"
    found = _TF_MESSAGE.findall(text)
    message = found[0] if found else text.strip().splitlines()[-1] if text.strip() else type(exc).__name__
    # The text parser names the grammar rule it was matching (a C++ template name a screen long): drop it.
    return _PARSE_RULE.sub("parse error", " ".join(message.split())) + note


def _without_path(message: str, path: str) -> str:
    # USD often starts its message with the file's own path: the caller says it once.
    for prefix in (os.path.abspath(path), path):
        if message.startswith(prefix):
            return message[len(prefix):].lstrip(":").strip()
    return message


def usd_failure(path: str, exc: BaseException, what: str) -> InvalidDataError:
    """An :class:`InvalidDataError` for `path` saying `what` failed, with USD's reason."""
    message = _without_path(tf_message(exc), path)
    return InvalidDataError(f"{what}: {message}" if message else what, Location(path=path))
