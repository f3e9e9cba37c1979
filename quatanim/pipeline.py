"""File to file: the steps behind ``quatanim resample``, for one input or many (see :mod:`quatanim.batch`)."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import budget, io, timegrid
from .batch import Outcome, Summary, Task, run_local
from .choices import EXTRAPOLATIONS, METHODS, TRANSLATION_MODES, check_choice
from .errors import InvalidDataError, Location, OptionError, OutputError, QuatanimError, UnsupportedFormatError
from .model import Animation
from .resampled import ResampledAnimation

__all__ = ["Settings", "Summary", "batch_outputs", "resample_file", "resample_many"]

# When the library blames a parameter the caller did not set, the caller set
# the other one of its pair (fps instead of step, start instead of end) or
# neither, and then the file's own range is at fault.
_RELATED = {"step": ("step", "fps"), "fps": ("fps", "step"), "start": ("start", "end"), "end": ("end", "start")}


@dataclass(frozen=True)
class Settings:
    """Everything ``resample`` needs besides the input and output paths, checked at construction.

    Parameters
    ----------
    step, fps : float, optional
        The grid step in time codes, or samples per second; at most one.
    start, end : float, optional
        The grid's range (default: the file's range, else its keys').
    method, extrapolate, translation : str
        One of :data:`quatanim.METHODS`, ``EXTRAPOLATIONS`` and ``TRANSLATION_MODES``.
    tracks : tuple of str
        Track names or glob patterns to keep (default: all).
    output_format : str, optional
        A name from :func:`quatanim.io.format_names` overriding the output suffix.
    writer_options : dict
        Options for the output format's writer (``rotation_format``, ``override``).
    animations : tuple of str
        Multi-clip inputs (glTF): the clips to read, by name or decimal index.
    keep_end : bool or None
        Keep the end pose: add one last sample at `end` when it is off the grid.
        None (the default) keeps it unless the output format stores one fixed
        rate (BVH), where the grid ends on its last whole step.
    angular_velocity : bool
        JSON output: each rotating track also gets its angular velocity per sample.

    Raises
    ------
    OptionError
        A value that cannot work; ``.parameter`` names the field.
    UnsupportedFormatError
        An unknown output format or writer option.
    """

    step: float | None = None
    fps: float | None = None
    start: float | None = None
    end: float | None = None
    method: str | None = None  # None: each track's recorded interpolation, else slerp
    extrapolate: str = "hold"
    translation: str = "linear"
    tracks: tuple[str, ...] = ()
    output_format: str | None = None
    writer_options: dict[str, Any] = field(default_factory=dict)
    animations: tuple[str, ...] = ()
    keep_end: bool | None = None
    angular_velocity: bool = False

    def _check_switches(self) -> None:
        if not (self.keep_end is None or isinstance(self.keep_end, bool)):
            raise OptionError(f"Expected `keep_end` to be True, False or None, got {self.keep_end!r}.", "keep_end")
        if not isinstance(self.angular_velocity, bool):
            raise OptionError(f"Expected `angular_velocity` to be True or False, got {self.angular_velocity!r}.",
                              "angular_velocity")

    def __post_init__(self) -> None:
        if self.step is not None and self.fps is not None:
            raise OptionError("Give either `step` or `fps`, not both.", "fps")
        timegrid.resolve_step(24.0, step=self.step, fps=self.fps)
        timegrid.check_range(self.start, self.end)
        if self.method is not None:
            check_choice(self.method, "method", METHODS)
        check_choice(self.extrapolate, "extrapolate", EXTRAPOLATIONS)
        check_choice(self.translation, "translation", TRANSLATION_MODES)
        self._check_switches()
        for name in ("tracks", "animations"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(item, str) for item in value):
                raise OptionError(f"Expected `{name}` to be a tuple of strings, got {value!r}.", name)
            object.__setattr__(self, name, tuple(value))
        if self.output_format is not None and self.output_format.lower() not in io.format_names():
            raise UnsupportedFormatError(
                f"Expected `output_format` to be one of {', '.join(io.format_names())}, got {self.output_format!r}.")
        options = dict(self.writer_options)
        known = {name for fmt in io.FORMATS for name in fmt.writer_options}
        unknown = sorted(set(options) - known)
        if unknown:
            raise UnsupportedFormatError(f"no writer has the option {', '.join(map(repr, unknown))}")
        if options.get("rotation_format") in (None, "quat"):
            options.pop("rotation_format", None)  # quaternions are every writer's default
        else:
            from . import euler

            euler.parse_rotation_format(options["rotation_format"])
        if not options.get("override", True):
            del options["override"]
        object.__setattr__(self, "writer_options", options)

    def check_output(self, output_path: str, inputs: tuple[str, ...] = ()) -> io.Format:
        """Refuse `output_path` (and writer options its format does not take) before any work."""
        fmt = io.check_output(output_path, inputs, self.output_format)
        io.check_writer_options(fmt, self.writer_options, output_path)
        return fmt

    def blame(self, exc: OptionError, input_path: str) -> QuatanimError:
        """`exc` as the caller's error if it set the parameter at fault, else as the input file's."""
        related = _RELATED.get(exc.parameter or "", ())
        if isinstance(exc, timegrid.GridSizeError):  # too many samples: the range given is as much at fault
            related = (*related, "end", "start")
        for name in related:
            if getattr(self, name) is not None:
                if name != exc.parameter:
                    return OptionError(exc.message, name, exc.location)
                return exc
        if exc.parameter is None:
            return InvalidDataError(exc.message, Location(path=input_path))
        if exc.parameter in _RELATED:
            # Nothing the caller gave: the range or rate comes from the file.
            inner = exc.message.replace("`", "").rstrip(".")
            hint = "give `step` or `fps`" if exc.parameter in ("step", "fps") else "give `start` and `end`"
            return InvalidDataError(f"the file's own time range and rate give no usable grid "
                                    f"({inner[:1].lower()}{inner[1:]}); {hint}", Location(path=input_path))
        return exc


def resample_file(input_path: str, output_path: str, settings: Settings) -> Summary:
    """Read, resample on one grid, write atomically. Errors name the input file.

    An input with no animated track at all is written through unchanged
    (converted if the output format differs): a static asset in a bake step is
    not an error. Its summary's status is ``"unchanged"``. From glTF to glTF,
    every clip (or those in ``settings.animations``) is resampled on its own grid.

    Raises
    ------
    QuatanimError
        Bad input or unwritable output.
    OptionError
        Settings that cannot work for this file, when the caller gave the
        parameter at fault (raised before any file is written). When the
        caller did not (a file whose keys span 1e308), the error is the file's,
        an :class:`InvalidDataError` naming it.
    """
    fmt = settings.check_output(output_path, (input_path,))
    source = io.find_format(input_path)[0]
    if fmt.multi_clip and source.multi_clip:
        return _resample_clips(input_path, output_path, settings, fmt, source)
    with warnings.catch_warnings():
        if settings.start is not None and settings.end is not None:
            # The reader's advice to give a start and an end (keys outside USD's stage range) is taken already.
            warnings.filterwarnings("ignore", message=r".*lie outside the stage's range")
        animation = io.load(input_path, animations=settings.animations)
    if not animation.tracks:
        io.save(animation, output_path, settings.output_format, **_writer_options(fmt, settings))
        return Summary("unchanged")
    animation = select_tracks(animation, settings.tracks, input_path)
    check_structure(fmt, animation, input_path, output_path)
    try:
        return _resample_to(animation, input_path, output_path, settings, fmt)
    except MemoryError:
        raise QuatanimError("out of memory while resampling: use a coarser grid (a larger --step or a lower "
                            "--fps) or fewer tracks", Location(path=input_path)) from None


#: Samples (over all tracks) below which the memory and disk budget is not looked up: a few MB at most,
#: less than the interpreter's own working set, where reading /proc would cost more than the resample.
#: A shortfall that small still ends as a MemoryError, reported as out of memory for this input.
SMALL_WORK = 65_536

#: Grids longer than this are streamed to writers that can take them block by block; shorter ones are
#: evaluated at once (one lookup for every channel of a track, cheaper for the many small files of a batch).
STREAM_ABOVE = 65_536


def select_tracks(animation: Animation, patterns: Sequence[str], path: str | None = None) -> Animation:
    """The tracks `patterns` name (:meth:`Animation.select`); all of them without patterns.

    Raises
    ------
    QuatanimError
        Naming `path`, when patterns are given and match no track.
    """
    if not patterns:
        return animation
    animation = animation.select(patterns)
    if not animation.tracks:
        raise no_track_matches(patterns, path)
    return animation


def no_track_matches(patterns: Sequence[str], path: str | None = None) -> QuatanimError:
    """The error for a track selection that matches nothing."""
    return QuatanimError(f"no track matches {', '.join(map(repr, patterns))}", Location(path=path))


def _resample_to(animation: Animation, input_path: str, output_path: str, settings: Settings,
                 fmt: io.Format) -> Summary:
    """Resample on the settings' grid and write: block by block where the writer streams."""
    writer = fmt.adapter()

    def affordable(samples: int) -> None:  # before the grid itself is allocated
        if samples * len(animation.tracks) > SMALL_WORK:
            budget.check(animation.tracks, samples, input_path, writer, output_path)

    grid = _grid(animation, input_path, settings, affordable, fmt)
    options = _writer_options(fmt, settings, animation)
    resampler = _resampler(animation)
    try:
        if settings.angular_velocity:
            # Of the input's curves at the grid times, not of the resampled samples.
            options["angular_velocities"] = animation.angular_velocities(grid, settings.method, settings.extrapolate)
        result: Animation | ResampledAnimation
        if getattr(writer, "STREAMS", False) and resampler is Animation.resample and grid.shape[0] > STREAM_ABOVE:
            # The writer evaluates the samples block by block as it writes them: memory does not grow with them.
            grid.flags.writeable = False  # our own grid, valid by construction: shared, not copied
            result = ResampledAnimation(animation, grid, settings.method, settings.extrapolate, settings.translation)
        else:
            result = resampler(animation, times=grid, method=settings.method, extrapolate=settings.extrapolate,
                               translation=settings.translation)
    except QuatanimError as exc:
        raise exc.at(path=input_path) from None
    try:
        io.save(result, output_path, settings.output_format, **options)
    except QuatanimError as exc:  # a streamed sample refused while writing names the input too
        raise exc.at(path=input_path) from None
    return Summary("ok", len(result.tracks), sum(len(t) for t in animation.tracks), len(result.tracks) * grid.shape[0])


def check_structure(fmt: io.Format, animation: Animation, input_path: str, output_path: str) -> None:
    """Refuse, before the work, what no grid can make writable in `fmt` (BVH without joints), by the adapter's
    optional ``check_structure``, naming the output (the input for standard output), as a later refusal would."""
    early = getattr(fmt.adapter(), "check_structure", None)
    if early is not None:
        early(animation, input_path if output_path == io.STDIO else output_path)


def _grid(animation: Animation, input_path: str, settings: Settings,
          check_size: Callable[[int], None] | None = None, output: io.Format | None = None) -> Any:
    keep_end = settings.keep_end
    if keep_end is None:
        keep_end = not (output is not None and output.uniform_grid)
    try:
        grid = animation.grid(step=settings.step, fps=settings.fps, start=settings.start, end=settings.end,
                              keep_end=keep_end, check_size=check_size)
        if settings.keep_end is None and not keep_end:
            grid = _frame_lost_to_rounding(animation, grid, settings, check_size)
            _warn_end_left_out(animation, grid, settings, input_path)
        return grid
    except OptionError as exc:
        raise settings.blame(exc, input_path) from None
    except QuatanimError as exc:  # the keys' own times cannot make a grid (overflowing span, resolution)
        raise exc.at(path=input_path) from None


def _frame_lost_to_rounding(animation: Animation, grid: Any, settings: Settings,
                            check_size: Callable[[int], None] | None) -> Any:
    """`grid` with one more whole frame where the clip's end falls short of it only by the storage's rounding.

    glTF stores seconds as float32: a clip baked at 30 fps ends at float32(68/30), 1.6e-8 s before frame 68,
    and a fixed-rate output would lose the last frame to that rounding. The frame holds the end pose (the
    distance is below what the file can tell apart from it), so it is added -- except under
    ``extrapolate='error'``, which refuses any sample past the keys, and when the caller gave the end.
    """
    if animation.source.get("format") != "gltf" or settings.end is not None or settings.extrapolate == "error":
        return grid
    end = float(animation.grid(step=settings.step, fps=settings.fps, start=float(grid[-1]), end=None)[-1])
    if grid.size < 2 or end <= float(grid[-1]):
        return grid
    step = (float(grid[-1]) - float(grid[0])) / (grid.size - 1)
    if float(grid[-1]) + step - end > _stored_time_resolution(animation, end):
        return grid
    return animation.grid(step=settings.step, fps=settings.fps, start=settings.start, end=float(grid[-1]) + step,
                          keep_end=False, check_size=check_size)


def _stored_time_resolution(animation: Animation, time: float) -> float:
    """How far apart, in time codes, two times near `time` must be for the input file to tell them apart.

    glTF stores seconds as float32; other formats' times are exact here (0).
    """
    if animation.source.get("format") != "gltf":
        return 0.0
    tcps = animation.time_codes_per_second
    return float(np.spacing(np.float32(abs(time) / tcps))) * tcps


def _warn_end_left_out(animation: Animation, grid: Any, settings: Settings, input_path: str) -> None:
    """A fixed-rate output (BVH) holds whole frames only: warn, naming the remedy, when the end pose is left out.

    The step is the real grid's own, so the suggested `end` is its next frame whatever chose the step. The end
    is found on a grid of at most three samples from the real grid's last step, made by the same rules (the
    slack that snaps a last frame onto the end included).
    """
    tcps = animation.time_codes_per_second
    if grid.size > 1:
        step = (float(grid[-1]) - float(grid[0])) / (grid.size - 1)
        before = float(grid[-2])
    else:  # one frame: the step the grid would have taken (Animation.grid's rule)
        fps = settings.fps or (None if settings.step else animation.source.get("frames_per_second"))
        step = timegrid.resolve_step(tcps, step=settings.step, fps=fps)
        before = float(grid[0]) - step
    tail = animation.grid(step=settings.step, fps=settings.fps, start=before, end=settings.end)
    if tail.size <= 2:  # the real grid's last frame is the clip's end
        return
    from .io.bvh import EndPoseLeftOutWarning

    end, after = float(tail[-1]), float(tail[-1] - grid[-1])
    if after <= _stored_time_resolution(animation, end):  # the last frame is the end, as the file stores it
        return
    warnings.warn(EndPoseLeftOutWarning(
        f"{input_path}: the clip ends at time code {end:.12g}, {after / tcps:.6g} s after its last whole frame; "
        f"a fixed frame time holds whole frames only, so the end pose is not written: give `end` "
        f"{float(grid[-1]) + step:.12g} for one more frame (the end pose, held), or a `step` or "
        "`fps` that divides the clip's length"), stacklevel=2)


def _resample(animation: Animation, input_path: str, settings: Settings) -> Animation:
    grid = _grid(animation, input_path, settings)
    try:
        return _resampler(animation)(animation, times=grid, method=settings.method, extrapolate=settings.extrapolate,
                                     translation=settings.translation)
    except QuatanimError as exc:
        raise exc.at(path=input_path) from None


def _resampler(animation: Animation) -> Callable[..., Animation]:
    """The adapter's own ``resample`` for what it read (glTF samplers as the spec evaluates them), if it has one."""
    for fmt in io.FORMATS:
        if fmt.name == animation.source.get("format"):
            adapter = fmt.adapter()
            resample: Callable[..., Animation] = getattr(adapter, "resample", Animation.resample)
            needed = getattr(adapter, "resamples", None)  # only some of its animations need it (USD rotate ops)
            return resample if needed is None or needed(animation) else Animation.resample
    return Animation.resample


def _writer_options(fmt: io.Format, settings: Settings, animation: Animation | None = None) -> dict[str, Any]:
    options = dict(settings.writer_options)
    if fmt.name == "gltf":
        options.setdefault("interpolation", "STEP" if settings.method == "step" else "LINEAR")
    if "frames_per_second" in fmt.writer_options and "frames_per_second" not in options:
        # The baked rate: --fps, else the rate the source was keyed at (USD's framesPerSecond, BVH's Frame Time).
        rate = settings.fps or (animation.source.get("frames_per_second") if animation is not None else None)
        if rate:
            options["frames_per_second"] = float(rate)
    return options


def _resample_clips(input_path: str, output_path: str, settings: Settings, fmt: io.Format,
                    source: io.Format) -> Summary:
    """Multi-clip to multi-clip (glTF -> glTF): every selected clip (all by default) on its own grid."""
    clips = io.load_clips(input_path, settings.animations)
    module = source.adapter()
    try:
        if hasattr(module, "resample_clips"):  # the adapter's own rule for a clip's grid and kept channels
            result = module.resample_clips(clips, settings.tracks, settings.step, settings.fps, settings.start,
                                           settings.end, settings.method, settings.extrapolate, settings.translation)
        else:
            chosen = [clip.select(settings.tracks) if settings.tracks else clip for clip in clips]
            if settings.tracks and not any(clip.tracks for clip in chosen):
                raise no_track_matches(settings.tracks)
            result = [_resample(clip, input_path, settings) if clip.tracks else clip for clip in chosen]
    except OptionError as exc:
        raise settings.blame(exc, input_path) from None
    except QuatanimError as exc:
        raise exc.at(path=input_path) from None
    io.save(result, output_path, settings.output_format, **_writer_options(fmt, settings))
    return Summary("ok", sum(len(c.tracks) for c in result), sum(len(t) for c in clips for t in c.tracks),
                   sum(len(t) for c in result for t in c.tracks))


def batch_outputs(inputs: Iterable[str], output_dir: str, output_format: str | None,
                  create: bool = True) -> list[tuple[str, str]]:
    """Pair each input with ``output_dir/<its name>``, in `output_format` or its own format.

    The folder is created, with its parents, when missing (unless `create` is false).

    Raises
    ------
    OutputError
        If the folder cannot be created, or two inputs would write the same file.
    """
    if not output_dir:
        raise OutputError("the output folder's path is empty")
    if os.path.exists(output_dir) and not os.path.isdir(output_dir):
        raise OutputError("is not a folder; --output-dir needs a folder", Location(path=output_dir))
    pairs: list[tuple[str, str]] = []
    claimed: dict[str, str] = {}
    for source in inputs:
        stem = os.path.splitext(os.path.basename(source))[0]
        _, suffix = io.find_format(source, output_format)
        target = os.path.join(output_dir, stem + suffix)
        if target in claimed:
            raise OutputError(f"both {claimed[target]} and {source} would be written here", Location(path=target))
        claimed[target] = source
        pairs.append((source, target))
    if not create:
        return pairs
    try:
        os.makedirs(output_dir, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the output folder: {exc.strerror or exc}",
                          Location(path=output_dir)) from None
    return pairs


def resample_many(pairs: list[tuple[str, str]], settings: Settings, jobs: int = 1,
                  on_done: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """Resample every (input, output) pair in `jobs` processes; a failure is reported and the rest go on."""
    return run_local(resample_file, [Task(source, target) for source, target in pairs], settings, jobs, on_done)
