"""Memory and output size, estimated from the grid and the tracks before any sample is computed.

A typo such as ``--fps 2e7`` must be refused with the numbers that matter, not
discovered by the out-of-memory killer. The estimates are deliberately simple:
bytes per sample from the channels each track has, plus the kernels' working
set, against the memory this process may still use (the machine's available
memory, a cgroup limit, and ``RLIMIT_AS``, whichever is least).
"""

from __future__ import annotations

import os
import resource
from dataclasses import dataclass
from types import ModuleType
from collections.abc import Iterable

from .errors import Location, QuatanimError

__all__ = ["DEFAULT_WRITER_BYTES", "Estimate", "available_memory", "check", "estimate"]

#: Bytes per number a non-streaming writer is assumed to hold besides the samples (one float64 copy).
DEFAULT_WRITER_BYTES = 8
# Working set of the kernels for the track being sampled, per sample: the lookup (segment and
# offset), the clamped times and a few temporaries of the widest channel.
_KERNEL_BYTES = 96
# Streaming writers hold one block of every channel, its text, and a write buffer.
_STREAM_BYTES = 64 << 20
# Shortest JSON text of a float64 plus its comma ("0.0,"): a lower bound for the file size.
_MIN_NUMBER_TEXT = 4
_DISK_CHECK_FROM = 64 << 20
# Typical JSON text of a resampled float64 with its separator: 17 significant digits, sign and exponent.
_NUMBER_TEXT = 21


@dataclass(frozen=True)
class Estimate:
    """What resampling `samples` samples of these tracks takes.

    Attributes
    ----------
    samples : int
        Samples per track.
    memory : int
        Peak bytes beyond what the keys already use.
    output : int
        Typical size of the JSON text, in bytes.
    output_floor : int
        A size the JSON text cannot be below, in bytes.
    """

    samples: int
    memory: int
    output: int
    output_floor: int


def _widths(tracks: Iterable) -> list[int]:
    """Floats per sample of each track: its time plus every channel's components."""
    widths = []
    for track in tracks:
        width = 1
        width += 4 if track.rotations is not None else 0
        width += sum(3 for name in ("translations", "scales") if getattr(track, name, None) is not None)
        widths.append(width)
    return widths


def estimate(tracks: Iterable, samples: int, streaming: bool, to_memory: bool = False,
             writer_bytes: int = DEFAULT_WRITER_BYTES) -> Estimate:
    """Estimate the cost of resampling `tracks` to `samples` samples each.

    Parameters
    ----------
    tracks : iterable of Track
    samples : int
    streaming : bool
        The writer takes the samples block by block (JSON): only the grid grows with `samples`.
        Otherwise every track's samples are held at once, and the writer copies them once more.
    to_memory : bool
        The output is built in memory (standard output): add the text, twice (pieces and joined).
    writer_bytes : int
        What a writer that does not stream holds per number of the samples it is given, beyond
        the arrays themselves (a format module may say, as ``WRITER_BYTES_PER_NUMBER``).
    """
    widths = _widths(tracks)
    numbers = samples * sum(widths)
    output = numbers * _NUMBER_TEXT
    grid = 16 * samples  # the grid, and the index array it is computed from
    if streaming:
        memory = grid + _STREAM_BYTES
    else:
        values = samples * sum(w - 1 for w in widths)
        memory = grid + (8 + writer_bytes) * values + _KERNEL_BYTES * samples
    if to_memory:
        memory += 2 * output
    return Estimate(samples, memory, output, numbers * _MIN_NUMBER_TEXT)


def _read_int(path: str) -> int | None:
    try:
        with open(path) as handle:
            text = handle.read().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _meminfo(field: str) -> int | None:
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_headroom() -> int | None:
    """Bytes left under this process's cgroup memory limit (v2 or v1), or None if unlimited."""
    try:
        with open("/proc/self/cgroup") as handle:
            entries = [line.rstrip("\n").split(":", 2) for line in handle]
    except OSError:
        return None
    for _, controllers, relative in entries:
        base = "/sys/fs/cgroup" + (relative if relative != "/" else "")
        if controllers == "":
            limit, used = _read_int(base + "/memory.max"), _read_int(base + "/memory.current")
        elif "memory" in controllers.split(","):
            base = "/sys/fs/cgroup/memory" + (relative if relative != "/" else "")
            limit, used = _read_int(base + "/memory.limit_in_bytes"), _read_int(base + "/memory.usage_in_bytes")
        else:
            continue
        if limit is not None and used is not None and limit < 1 << 60:
            return max(limit - used, 0)
    return None


def _address_space_headroom() -> int | None:
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        with open("/proc/self/status") as handle:
            size = next(int(line.split()[1]) * 1024 for line in handle if line.startswith("VmSize:"))
    except (OSError, StopIteration, ValueError):
        return None
    return max(soft - size, 0)


def _physical_memory() -> int | None:
    """Where there is no /proc/meminfo: the machine's memory, as an upper bound."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def available_memory() -> int | None:
    """Bytes this process can still allocate, as far as the system tells; None if unknown."""
    limits = [x for x in (_meminfo("MemAvailable") or _physical_memory(), _cgroup_headroom(),
                          _address_space_headroom()) if x is not None]
    return min(limits) if limits else None


def _size(count: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20)):
        if count >= scale:
            return f"{count / scale:.1f} {unit}"
    return f"{count / 1024:.0f} KiB"


def check(tracks: Iterable, samples: int, path: str, writer: ModuleType, output_path: str | None = None) -> Estimate:
    """Refuse, before any allocation, work that cannot fit in memory or on the output's disk.

    Parameters
    ----------
    tracks : iterable of Track
    samples : int
        Samples per track on the grid.
    path : str
        The input file, named in the error.
    writer : module
        The output's format module: its ``STREAMS`` (it takes a
        :class:`~quatanim.resampled.ResampledAnimation`) and ``WRITER_BYTES_PER_NUMBER``
        (see :func:`estimate`), where it has them.
    output_path : str, optional
        The output file (``'-'`` for standard output); its file system's free space is checked
        for streaming (JSON) output.

    Raises
    ------
    QuatanimError
        Naming `path`, the sample count and the estimate.
    """
    tracks = list(tracks)
    streaming = bool(getattr(writer, "STREAMS", False))
    writer_bytes = int(getattr(writer, "WRITER_BYTES_PER_NUMBER", DEFAULT_WRITER_BYTES))
    cost = estimate(tracks, samples, streaming, output_path == "-", writer_bytes)
    available = available_memory()
    if available is not None and cost.memory > available:
        raise QuatanimError(
            f"resampling to {samples:,} samples per track would need about {_size(cost.memory)} of memory, "
            f"more than the {_size(available)} available; use a larger step or fewer tracks",
            Location(path=path),
        )
    # Small outputs are left to the write itself (ENOSPC names the output); this catches the huge ones.
    if streaming and output_path not in (None, "-") and cost.output_floor > _DISK_CHECK_FROM:
        folder = os.path.dirname(os.path.abspath(output_path))
        try:
            stat = os.statvfs(folder)
        except OSError:
            return cost
        free = stat.f_bavail * stat.f_frsize
        if stat.f_blocks and cost.output_floor > free:
            raise QuatanimError(
                f"resampling to {samples:,} samples per track would write at least {_size(cost.output_floor)} "
                f"(about {_size(cost.output)}), more than the {_size(free)} free in {folder}; "
                "use a larger step or fewer tracks",
                Location(path=path),
            )
    return cost
