"""Readers and writers: one module per format, one row per format in :data:`FORMATS`.

Every format module (an *adapter*) offers the same functions:

``read(path, **options) -> Animation``
    Parse a file. Errors are :class:`~quatanim.errors.QuatanimError` naming the
    file and the place. A multi-clip format takes ``animations=`` (names or
    decimal indices) and refuses a file with several clips when none is chosen.
``read_clips(path, animations=()) -> list[Animation]``
    Multi-clip formats only: every (or every selected) clip, its name in
    ``animation.source["clip"]``.
``write(animation, path, **options) -> None``
    Write a file at `path`, which is a temporary path beside the destination
    (see :func:`save`); a multi-clip writer also accepts a list of Animations.
``dumps(animation, **options) -> bytes``
    Text formats only: the file's bytes, for standard output (``-o -``).
``loads(data, path) -> Animation``
    Optional: parse bytes, which lets the format be read from standard input.
``check_writable(animation, path, **options) -> None``
    Optional: refuse, before any file is created, what the format cannot store.
``referenced_files(path) -> list[str]``
    Optional: the other files the file at `path` uses (glTF: external buffers
    and images), which side files such as a report must not replace.
``check_structure(animation, path) -> None``
    Optional: refuse, before any resampling, what no grid can make writable
    (BVH: no joint hierarchy, a track for no joint, a rest scale).
``stored(animation, **options) -> Animation``
    Optional, for formats that store less than float64: the animation as the
    written file will hold it, read back in float64 (times rounded as stored, in
    the file's time base; values rounded to each attribute's type), one track per
    track in order, each with ``source["storage"]`` naming the types and
    ``source["resolves"]`` the numpy dtype (per channel) a reader's interpolated
    values come out in. Without it,
    the format holds every float64 exactly (see :func:`stored`).
``resolve(track, times) -> dict``
    Optional, with ``stored``: a stored track's values at `times` (its time codes)
    as the format's own readers compute them (USD: GfSlerp and GfLerp in the
    attribute's precision). Without it, the stored keys are interpolated by
    :meth:`~quatanim.model.Track.sample` and rounded to ``source["resolves"]``.

A new format is one such module plus one :class:`Format` row below. Modules
are imported on first use, so that JSON work never imports pxr.
"""

from __future__ import annotations

import importlib
import os
import re
import stat
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

from ..errors import InvalidDataError, Location, OptionError, OutputError, QuatanimError, UnsupportedFormatError
from .atomic import atomic_path

if TYPE_CHECKING:  # the CLI reads the table for --help, which must not import numpy
    from ..model import Animation
    from ..resampled import ResampledAnimation

__all__ = [
    "FORMATS",
    "STDIO",
    "STDIO_FORMAT",
    "Format",
    "check_input",
    "check_output",
    "check_report_path",
    "check_writer_options",
    "find_format",
    "format_names",
    "load",
    "load_clips",
    "resolver",
    "save",
    "stored",
]

#: The path that means standard input or output.
STDIO = "-"

#: The module of the USD adapter, in one place so that moving it is a one-line change.
USD_MODULE = "quatanim.io.usd"


@dataclass(frozen=True)
class Format:
    """One file format: which suffixes it has, which module handles it, what it can do.

    Attributes
    ----------
    name : str
        The format's name, as ``--format`` takes it (``json``, ``usd``).
    suffixes : tuple of str
        File suffixes, lower case with the dot; the first is the default one.
        Each suffix (without the dot) is also accepted by ``--format``.
    module : str
        The adapter module, imported on first use.
    readable, writable : bool
        Whether the adapter reads, and writes, the format.
    binary : tuple of str
        The suffixes whose files are binary, so they cannot go to standard output.
    writer_options : tuple of str
        The keyword options the writer takes; any other is refused.
    multi_clip : bool
        Whether a file holds several animations (clips), read with ``read_clips``.
    title : str
        The name shown in messages (``JSON``, ``USD``).
    forbidden_in_names : str
        Characters the format cannot store in a track name (refused at write time).
    bytes_in_memory_per_byte : float
        Rough memory needed per byte of file while reading, to refuse inputs
        that could not fit before reading them.
    library_errors : tuple of str
        Packages (such as ``pxr``) whose exceptions, raised while writing, are
        write failures (a full disk, a file size limit) rather than bugs.
    uniform_grid : bool
        The format stores samples at one fixed rate (BVH's Frame Time): the
        default grid then ends on the last whole step instead of adding the end
        pose off the grid (``keep_end``).
    """

    name: str
    suffixes: tuple[str, ...]
    module: str
    readable: bool = True
    writable: bool = True
    binary: tuple[str, ...] = ()
    writer_options: tuple[str, ...] = ()
    multi_clip: bool = False
    title: str = ""
    forbidden_in_names: str = ""
    bytes_in_memory_per_byte: float = 1.0
    library_errors: tuple[str, ...] = ()
    uniform_grid: bool = False

    @property
    def label(self) -> str:
        """The name for messages: `title`, else `name`."""
        return self.title or self.name

    def adapter(self) -> ModuleType:
        """The format's module (imported now if it was not yet)."""
        return importlib.import_module(self.module)


#: Every format quatanim reads or writes.
FORMATS: tuple[Format, ...] = (
    # Parsed JSON holds Python floats and lists (~32 bytes per number of ~10 characters).
    Format("json", (".json",), "quatanim.io.jsonio", writer_options=("rotation_format", "angular_velocities"),
           title="JSON", bytes_in_memory_per_byte=4.0),
    # USD truncates names at NUL (a C string), so it could not read back its own output.
    Format("usd", (".usd", ".usda", ".usdc", ".usdz"), USD_MODULE, binary=(".usdc", ".usdz"),
           writer_options=("override", "frames_per_second"), title="USD", forbidden_in_names="\0",
           library_errors=("pxr",)),
    Format("gltf", (".gltf", ".glb"), "quatanim.io.gltf", binary=(".glb",), writer_options=("interpolation",),
           multi_clip=True, title="glTF"),
    Format("bvh", (".bvh",), "quatanim.io.bvh", title="BVH", uniform_grid=True),
)

#: Standard input and output carry this format unless told otherwise.
STDIO_FORMAT = "json"


def format_names() -> tuple[str, ...]:
    """Every name ``--format`` accepts: format names, then suffixes without the dot."""
    names = [fmt.name for fmt in FORMATS]
    names += [suffix[1:] for fmt in FORMATS for suffix in fmt.suffixes if suffix[1:] not in names]
    return tuple(names)


def find_format(path: str, format: str | None = None) -> tuple[Format, str]:
    """The format of `path` (by its suffix) or of the named `format`, with the suffix it implies.

    ``format`` is a format name (``usd``) or a suffix without the dot (``usda``).
    Standard input and output (``-``) are JSON unless `format` says otherwise.
    """
    if not path:
        raise InvalidDataError("the path is empty; give a file name (or '-' for standard input or output)")
    if format:
        suffix = f".{format.lower().lstrip('.')}"
    elif path == STDIO:
        suffix = f".{STDIO_FORMAT}"
    else:
        suffix = os.path.splitext(path)[1].lower()
    for fmt in FORMATS:
        if suffix[1:] == fmt.name:
            return fmt, fmt.suffixes[0]
        if suffix in fmt.suffixes:
            return fmt, suffix
    known = ", ".join(suffix for fmt in FORMATS for suffix in fmt.suffixes)
    what = f"format {format!r}" if format else (f"suffix {suffix!r}" if suffix else "no suffix")
    raise UnsupportedFormatError(f"unknown file type ({what}); known suffixes: {known}", Location(path=path))


def _file_kind(mode: int) -> str | None:
    """What a non-regular file is, for the message refusing it (None for a regular file)."""
    for test, kind in ((stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return None if stat.S_ISREG(mode) else "not a regular file"


def available_memory() -> int:
    """Bytes of memory this process can still use (see :func:`quatanim.budget.available_memory`)."""
    from ..budget import available_memory as measured  # numpy-free, as this module must stay

    available = measured()
    return sys.maxsize if available is None else available


def _refuse_size(size: int, fmt: Format, path: str) -> None:
    needed = size * fmt.bytes_in_memory_per_byte
    available = available_memory()
    if needed > available:
        raise InvalidDataError(
            f"the file is {size / 2**30:.1f} GiB, and reading it would need about {needed / 2**30:.1f} GiB of "
            f"memory, more than the {available / 2**30:.1f} GiB available",
            Location(path=path),
        )


def check_input(path: str, fmt: Format) -> None:
    """Refuse, before opening it, an input that is missing, not a regular file, or too large to read.

    Opening a FIFO blocks until a writer comes, and a device such as
    ``/dev/zero`` never ends, so anything but a regular file is refused at once.
    """
    try:
        info = os.stat(path)  # follows symbolic links: /dev/zero linked as zero.json is a device
    except FileNotFoundError:
        raise InvalidDataError("no such file", Location(path=path)) from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise InvalidDataError(f"cannot read: {getattr(exc, 'strerror', None) or exc}", Location(path=path)) from None
    if stat.S_ISDIR(info.st_mode):
        raise InvalidDataError("is a directory, not a file", Location(path=path))
    kind = _file_kind(info.st_mode)
    if kind is not None:
        raise InvalidDataError(f"is {kind}, not a regular file; give a file (or '-' for standard input)",
                               Location(path=path))
    _refuse_size(info.st_size, fmt, path)


def _read_stdin(fmt: Format) -> bytes:
    """All of standard input, refused as soon as it outgrows the memory available."""
    where = "<stdin>"
    limit = int(available_memory() / fmt.bytes_in_memory_per_byte)
    stream = sys.stdin.buffer
    try:
        info = os.fstat(stream.fileno())
    except (OSError, ValueError):
        info = None
    if info is not None and stat.S_ISREG(info.st_mode):
        _refuse_size(info.st_size, fmt, where)
    chunks: list[bytes] = []
    total = 0
    while True:
        chunk = stream.read(1 << 20)
        if not chunk:
            return b"".join(chunks)
        total += len(chunk)
        if total > limit:
            raise InvalidDataError(f"standard input holds more than the {limit / 2**30:.1f} GiB that memory allows",
                                   Location(path=where))
        chunks.append(chunk)


def _readable(path: str, format: str | None) -> tuple[Format, ModuleType]:
    fmt, _ = find_format(path, format)
    if not fmt.readable:
        raise UnsupportedFormatError(f"quatanim cannot read {fmt.label} files", Location(path=path))
    if path == STDIO:
        module = fmt.adapter()
        if not hasattr(module, "loads"):
            raise UnsupportedFormatError(f"{fmt.label} cannot be read from standard input; give a file",
                                         Location(path="<stdin>"))
        return fmt, module
    check_input(path, fmt)
    return fmt, fmt.adapter()


def _selection(animations: Sequence[str]) -> tuple[str, ...]:
    if isinstance(animations, str):  # a lone name would otherwise be taken letter by letter
        return (animations,)
    return tuple(str(a) for a in animations)


def _refuse_selection(fmt: Format, path: str, animations: tuple[str, ...]) -> None:
    if animations and not fmt.multi_clip:
        raise OptionError(
            f"{fmt.label} files hold one animation, so `animations` ({', '.join(map(repr, animations))}) "
            "cannot select clips",
            "animations", Location(path=path),
        )


def load(path: str | os.PathLike[str], format: str | None = None, animations: Sequence[str] = ()) -> Animation:
    """Read an animation from a file (``-`` reads standard input, JSON unless `format` says otherwise).

    Parameters
    ----------
    path : str or path-like
    format : str, optional
        A format name or suffix (``json``, ``usda``) overriding the path's suffix.
    animations : sequence of str, optional
        Multi-clip formats: the clip to read, by name or decimal index. A file
        with several clips needs one. Refused for single-clip formats.

    Raises
    ------
    InvalidDataError
        The file is missing, not a regular file, too large, or invalid.
    UnsupportedFormatError
        The format is unknown or cannot be read.
    OptionError
        `animations` given for a single-clip format.
    """
    path = os.fspath(path)
    selection = _selection(animations)
    fmt, module = _readable(path, format)
    _refuse_selection(fmt, path, selection)
    options: dict[str, Any] = {"animations": selection} if fmt.multi_clip else {}
    if path == STDIO:
        animation: Animation = module.loads(_read_stdin(fmt), "<stdin>", **options)
        return animation
    animation = module.read(path, **options)
    return animation


def load_clips(path: str | os.PathLike[str], animations: Sequence[str] = (),
               format: str | None = None) -> list[Animation]:
    """Read every clip of a file (or the selected `animations`), one Animation each.

    A single-clip format gives ``[load(path)]``, and refuses a selection.
    """
    path = os.fspath(path)
    selection = _selection(animations)
    fmt, module = _readable(path, format)
    _refuse_selection(fmt, path, selection)
    if not fmt.multi_clip:
        return [load(path, format)]
    if path == STDIO:
        raise UnsupportedFormatError(f"{fmt.label} clips cannot be read from standard input; give a file",
                                     Location(path="<stdin>"))
    clips: list[Animation] = module.read_clips(path, animations=selection)
    return clips


def _os_folder(path: str) -> str:
    """The folder `path` is in, as the OS will walk it.

    Not normalised: ``missing/../out.json`` is refused by the OS because ``missing`` does not exist, though
    ``os.path.abspath`` folds it away to the current folder.
    """
    return os.path.dirname(path) or os.curdir


def _refuse_output_path(path: str) -> None:
    """Refuse an output path that names a folder, lies in no folder, or is not a regular file."""
    if path.endswith(("/", os.sep)):
        raise OutputError("the output path ends in a slash, which names a folder; give a file name",
                          Location(path=path))
    if os.path.isdir(path):
        raise OutputError("is a directory; give a file name", Location(path=path))
    directory = _os_folder(path)
    try:
        os.stat(directory)
    except NotADirectoryError:  # `afile/../out.json`: a file where the path needs a folder
        raise OutputError(f"{directory} goes through a file, not a folder", Location(path=path)) from None
    except (OSError, ValueError):
        raise OutputError("the output folder does not exist", Location(path=path)) from None
    if not os.path.isdir(directory):
        raise OutputError(f"{directory} is a file, not a folder", Location(path=path))
    try:
        kind = _file_kind(os.stat(path).st_mode)
    except FileNotFoundError:
        kind = None
    except (OSError, ValueError) as exc:
        raise OutputError(f"cannot write: {getattr(exc, 'strerror', None) or exc}", Location(path=path)) from None
    if kind is not None:  # renaming over a device or a FIFO would replace it with a plain file
        raise OutputError(f"is {kind}, not a regular file; give a file name (or '-' for standard output)",
                          Location(path=path))


def check_report_path(path: str, inputs: Sequence[str] = (), outputs: Sequence[str] = (),
                      created_folder: str | None = None) -> None:
    """Refuse a side file (such as a batch report) that cannot be written, before any work.

    Also refused: a path that is one of the `inputs` (the report would
    replace it) or one of the `outputs` (the report would replace what was
    just written, or be replaced by it), through links too. Its folder may be
    `created_folder`, which the caller creates before it writes (``--output-dir``).
    """
    _check_side_file_folder(path, created_folder)
    for source in inputs:
        if _replaces(path, source):
            raise OutputError(f"the report would replace the input {source}; write it somewhere else",
                              Location(path=path))
    if os.path.exists(path):  # only an existing file can be one that an input uses
        for source in inputs:
            for used in _referenced_files(source):
                if _replaces(path, used):
                    raise OutputError(f"the report would replace {used}, which the input {source} uses; write it "
                                      "somewhere else", Location(path=path))
    for output in outputs:
        if _replaces(path, output):
            raise OutputError(f"the report would replace the output {output}; write it somewhere else",
                              Location(path=path))


def _check_side_file_folder(path: str, created_folder: str | None) -> None:
    if os.path.isdir(path) or path.endswith(os.sep):
        raise OutputError("is a directory; give a file name", Location(path=path))
    folder = _os_folder(path)
    if not os.path.isdir(folder) and not (
            created_folder is not None and os.path.abspath(folder) == os.path.abspath(created_folder)):
        raise OutputError("the folder for this file does not exist", Location(path=path))


def _replaces(path: str, other: str) -> bool:
    """Whether writing `path` replaces `other` (the same path once links are resolved, or a hard link of it)."""
    return other != STDIO and (os.path.realpath(other) == os.path.realpath(path) or _same_file(other, path))


def _referenced_files(source: str) -> list[str]:
    """The other files `source` uses, by its adapter's optional ``referenced_files`` (none if it has none)."""
    if source == STDIO:
        return []
    try:
        fmt, _ = find_format(source)
    except QuatanimError:
        return []
    referenced = getattr(fmt.adapter(), "referenced_files", None)
    return list(referenced(source)) if referenced is not None else []


def _same_file(first: str, second: str) -> bool:
    """Whether both paths exist and are one file (hard links included)."""
    try:
        return os.path.samefile(first, second)
    except OSError:
        return False


def check_output(path: str, inputs: Sequence[str] = (), format: str | None = None) -> Format:
    """Refuse an output path before any work is done; return its format.

    Raises
    ------
    OutputError
        The path names a folder, its folder is missing, or it is one of the `inputs`.
    UnsupportedFormatError
        The format is unknown, cannot be written, or is binary and `path` is ``-``.
    """
    if not path:
        raise OutputError("the output path is empty; give a file name (or '-' for standard output)")
    if path != STDIO:
        _refuse_output_path(path)
    fmt, suffix = find_format(path, format)
    if not fmt.writable:
        raise UnsupportedFormatError(f"quatanim cannot write {fmt.label} files", Location(path=path))
    if path == STDIO:
        if suffix in fmt.binary:
            raise UnsupportedFormatError(
                f"{suffix[1:]} is a binary format and cannot be written to standard output; write a file",
                Location(path=path))
        return fmt
    for source in inputs:
        if source != STDIO and os.path.exists(path) and os.path.exists(source) and os.path.samefile(path, source):
            raise OutputError("the output is the input file; write somewhere else", Location(path=path))
    return fmt


def check_writer_options(fmt: Format, options: dict[str, Any], path: str) -> None:
    """Refuse writer `options` that `fmt`'s writer does not take."""
    unknown = sorted(set(options) - set(fmt.writer_options))
    if unknown:
        takes = ", ".join(fmt.writer_options) or "none"
        raise UnsupportedFormatError(
            f"the {fmt.label} writer has no option {', '.join(map(repr, unknown))} (its options: {takes})",
            Location(path=path))


def _check_names(fmt: Format, animations: list[Animation], path: str) -> None:
    """Refuse track names `fmt` cannot store, so that quatanim can read back what it writes."""
    for animation in animations:
        for track in animation.tracks:
            try:
                track.name.encode("utf-8")
            except UnicodeEncodeError as exc:  # a lone surrogate: no file format stores it
                raise OutputError(
                    f"the track name holds U+{ord(track.name[exc.start]):04X}, a lone surrogate that is not "
                    "valid Unicode text; rename the track",
                    Location(path=path, track=track.name.encode("utf-8", "backslashreplace").decode())) from None
            bad = [c for c in fmt.forbidden_in_names if c in track.name]
            if bad:
                raise OutputError(
                    f"{fmt.label} cannot store the character U+{ord(bad[0]):04X} in a track name; rename the track",
                    Location(path=path, track=track.name))


def _check_finite(animations: list[Animation], path: str) -> None:
    """No output may hold NaN or infinity (JSON would even write them as null)."""
    import numpy as np

    from ..resampled import ResampledAnimation

    for animation in animations:
        if isinstance(animation, ResampledAnimation):
            continue  # its writer checks each block as it is evaluated
        for track in animation.tracks:
            for field in ("times", "rotations", "translations", "scales"):
                values = getattr(track, field)
                if values is not None and not np.isfinite(values).all():
                    raise OutputError(f"the result holds non-finite {field}; nothing was written",
                                      Location(path=path, track=track.name))


def _clips(animation: Animation | ResampledAnimation | Sequence[Animation], fmt: Format,
           path: str) -> list[Animation]:
    from ..model import Animation
    from ..resampled import ResampledAnimation

    if isinstance(animation, ResampledAnimation):
        if not getattr(fmt.adapter(), "STREAMS", False):
            raise UnsupportedFormatError(f"the {fmt.label} writer cannot stream; give it a resampled Animation",
                                         Location(path=path))
        return [animation]  # type: ignore[list-item]  # evaluated, and checked finite, block by block
    clips = [animation] if isinstance(animation, Animation) else list(animation)
    for index, clip in enumerate(clips):
        if not isinstance(clip, Animation):
            raise InvalidDataError(f"Expected an Animation, got {type(clip).__name__} at index {index}.",
                                   Location(path=path))
    if len(clips) != 1 and not fmt.multi_clip:
        raise UnsupportedFormatError(f"{fmt.label} files hold one animation, got {len(clips)}", Location(path=path))
    return clips


def _write_stdout(data: bytes) -> None:
    """Write to file descriptor 1 directly: a failed write leaves nothing buffered to fail again at exit."""
    if sys.stdout is None:  # started with standard output closed (``>&-``)
        raise OutputError("standard output is closed", Location(path="<stdout>"))
    sys.stdout.flush()
    try:
        fd = sys.stdout.fileno()
    except (OSError, ValueError):  # a stand-in stream (a test runner's): no descriptor to write to
        fd = None
    view = memoryview(data)
    try:
        if fd is None:
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()
        while fd is not None and view:
            view = view[os.write(fd, view):]
    except BrokenPipeError:
        raise  # the reader went away (``| head``): the CLI ends quietly
    except OSError as exc:
        raise OutputError(f"cannot write: {exc.strerror or exc}", Location(path="<stdout>")) from None


def save(animation: Animation | ResampledAnimation | Sequence[Animation], path: str | os.PathLike[str],
         format: str | None = None, **options: Any) -> None:
    """Write `animation` to `path`, atomically (``-`` writes standard output).

    Parameters
    ----------
    animation : Animation, ResampledAnimation, or a list of Animations
        A list is for multi-clip formats (one clip each); other formats take one.
        A :class:`~quatanim.resampled.ResampledAnimation` is evaluated block by
        block as a streaming writer (``STREAMS = True``, such as JSON's) writes it.
    path : str or path-like
    format : str, optional
        A format name or suffix overriding the path's suffix.
    **options
        The format's writer options (JSON: ``rotation_format``; USD: ``override``).

    The file is written under a temporary name in the same folder and renamed
    over `path` only when complete, so a failure, SIGINT, SIGTERM or SIGHUP
    never leaves a partial or damaged output, and an existing file stays as it was.

    Raises
    ------
    UnsupportedFormatError
        Unknown format or writer option; a binary format to standard output;
        several animations for a single-clip format.
    OutputError
        The output cannot be written, or holds what the format cannot store.
    """
    path = os.fspath(path)
    fmt = check_output(path, format=format)
    check_writer_options(fmt, options, path)
    clips = _clips(animation, fmt, path)
    _check_names(fmt, clips, path)
    _check_finite(clips, path)
    module = fmt.adapter()
    payload: Animation | list[Animation] = clips if fmt.multi_clip else clips[0]
    if hasattr(module, "check_writable"):
        module.check_writable(payload, path, **options)
    if path == STDIO:
        _write_stdout(module.dumps(payload, **options))
        return
    _, suffix = find_format(path, format)
    # Through a symbolic link, replace the file it points to, and keep the link.
    target = os.path.realpath(path) if os.path.islink(path) else path
    with atomic_path(target, suffix) as temp:
        try:
            module.write(payload, temp, **options)
        except QuatanimError as exc:  # it says what; where is this output unless it says otherwise
            raise exc.at(path=path) from None  # (OutputError is also an OSError: not caught below)
        except OSError as exc:
            raise OutputError(f"cannot write: {exc.strerror or exc}", Location(path=path)) from None
        except Exception as exc:
            if not type(exc).__module__.startswith(fmt.library_errors or ("\0",)):
                raise
            raise OutputError(f"cannot write: {_library_message(exc)}", Location(path=path)) from None


def stored(animation: Animation, path: str, format: str | None = None, **options: Any) -> Animation:
    """`animation` as the file `path` (or `format`) would hold it, read back in float64.

    The writer's own rounding (its adapter's ``stored``), so that a result can be
    checked as it will be read: glTF holds float32 seconds and values, USD each
    attribute's own type. A format that stores float64 exactly (JSON) gives
    `animation` itself. `options` are the writer's options.

    Raises
    ------
    UnsupportedFormatError
        An unknown format.
    OutputError
        What the writer would refuse while rounding (glTF times that collide as float32).
    """
    module = find_format(path, format)[0].adapter()
    hook = getattr(module, "stored", None)
    if hook is None:
        return animation
    held: Animation = hook(animation, **options)
    return held


def resolver(format: str) -> Any:
    """The adapter's ``resolve`` for the format named `format` (a name or suffix), or None if it has none."""
    return getattr(find_format(STDIO, format)[0].adapter(), "resolve", None)


# USD's Tf errors read "Error in 'Function' at line N in file F : 'what happened'".
_QUOTED_REASON = re.compile(r" : '(.*?)'(?=\s*(?:Error in |$))", re.S)


def _library_message(exc: Exception) -> str:
    """The sentences a C++ library's exception holds, without its source file names."""
    reasons = list(dict.fromkeys(" ".join(r.split()) for r in _QUOTED_REASON.findall(str(exc))))
    text = reasons[0] if reasons else " ".join(str(exc).split()) or type(exc).__name__  # the first is the cause
    return text if len(text) <= 300 else text[:297] + "..."
