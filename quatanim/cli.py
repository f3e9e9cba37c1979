"""The ``quatanim`` command line: parse options, call the library, map errors to exit codes.

Exit status: 0 on success; 1 for bad or unreadable input and unwritable
output (one line on stderr, ``quatanim: error: FILE: where: what``); 2 for bad
flags; 130 when interrupted; 143 and 129 for SIGTERM and SIGHUP.

Only click and the format table are imported up front: ``--help`` must not
pay for numpy or pxr, which the commands import when they run.
"""

from __future__ import annotations

import functools
import os
import re
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar
from dataclasses import dataclass

import click

from . import io
from ._version import __version__
from .choices import EXTRAPOLATIONS, METHODS, REDUCE_CHOICES, REDUCE_METHODS, TRANSLATION_MODES

if TYPE_CHECKING:
    from .errors import QuatanimError

F = TypeVar("F", bound=Callable[..., Any])

_RESAMPLE_EXAMPLES = """
\b
Examples:
  quatanim resample samples/arm.json -o arm_baked.json
  quatanim resample samples/top.json -o - --fps 60
  quatanim resample shot.usda -o shot_baked.usdc --step 0.5 --method squad
  quatanim resample shot.usda -o shot_over.usda --override
  quatanim resample in.json -o out.json --start 0 --end 48 --extrapolate cycle
  quatanim resample shots/*.usd --output-dir baked/ --format usdc --jobs 2
  quatanim resample shots/*.json --output-dir baked/ --shard 3/16 --report shard3.jsonl
  quatanim resample shots/*.usd --output-dir /net/baked --scheduler tcp://10.0.0.5:8786
"""

#: Library parameter -> the flag that sets it. The library names parameters in
#: its messages (`step`); the CLI shows its own flags instead.
FLAGS = {
    "step": "--step", "fps": "--fps", "start": "--start", "end": "--end", "method": "--method",
    "extrapolate": "--extrapolate", "translation": "--translation", "rotation_format": "--rotation-format",
    "tracks": "--track", "animations": "--animation", "output_format": "--format", "override": "--override",
    "shard": "--shard", "interpolation": "--method", "angular_velocities": "--angular-velocity",
    "keep_end": "--keep-end", "scheduler": "--scheduler",
}
_PARAMETER = re.compile(r"`(\w+)`")


def _lower_first(text: str) -> str:
    """Messages start lower-case after ``quatanim: error:`` (see :func:`quatanim.errors.lower_first`)."""
    from .errors import lower_first

    return lower_first(text)


# Data errors name fields in backquotes too (`tracks`, `times`); only these
# parameter names can never be a whole field name, so only they become flags there.
_GRID_PARAMETERS = ("step", "fps", "start", "end", "animations", "keep_end")


def _as_flags(text: str, names: tuple[str, ...] | None = None) -> str:
    """`text` with the backquoted parameter names (all, or only `names`) shown as flags."""
    return _PARAMETER.sub(lambda m: FLAGS[m[1]] if m[1] in FLAGS and (names is None or m[1] in names) else m[0],
                          text)


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


class CommandError(click.ClickException):
    """A failure to report as ``quatanim: error: ...`` with exit status 1."""

    exit_code = 1

    def show(self, file: Any = None) -> None:
        click.echo(f"quatanim: error: {self.format_message()}", err=True)


class FlagError(click.UsageError):
    """A library error blamed on a flag the user gave: exit status 2, message already in our words."""


class _Group(click.Group):
    """Every error, flag errors included, is one line: ``quatanim: error: ...``."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, **extra)
        try:
            result = super().main(args, prog_name, complete_var, False, **extra)
        except click.ClickException as exc:
            message = _one_line(exc.format_message())
            if not isinstance(exc, (CommandError, FlagError)):
                message = _lower_first(message)  # click's words ("Invalid value"); ours may start with a path
            if isinstance(exc, click.UsageError) and exc.ctx is not None:
                message = f"{message.rstrip('.')} (see '{exc.ctx.command_path} --help')"
            click.echo(f"quatanim: error: {message}", err=True)
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("quatanim: interrupted", err=True)
            sys.exit(130)
        sys.exit(result if isinstance(result, int) else 0)


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    click.echo(f"quatanim: warning: {_one_line(_as_flags(str(message), _GRID_PARAMETERS))}", err=True)


def _given(ctx: click.Context | None, parameter: str | None) -> bool:
    """Whether the user gave the flag of library `parameter` on the command line."""
    if ctx is None or parameter is None or parameter not in FLAGS:
        return False
    flag = FLAGS[parameter]
    for param in ctx.command.params:
        if flag in getattr(param, "opts", ()) and param.name is not None:
            source = ctx.get_parameter_source(param.name)
            return source is not None and source.name in ("COMMANDLINE", "ENVIRONMENT")
    return False


def _library_error(exc: QuatanimError) -> click.ClickException:
    """The click exception that reports a library error: exit 2 for a flag the user gave, else 1."""
    from .errors import OptionError

    if isinstance(exc, OptionError) and _given(click.get_current_context(silent=True), exc.parameter):
        flag = FLAGS[exc.parameter or ""]
        where = f"{_one_line(exc.location)}: " if str(exc.location) else ""
        return FlagError(f"{where}invalid value for {flag}: {_lower_first(_as_flags(_one_line(exc.message)))}")
    return CommandError(_as_flags(exc.summary(), None if isinstance(exc, OptionError) else _GRID_PARAMETERS))


def _stopped(exc: BaseException) -> None:
    """End on a signal: one line, and the shell's status for it (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP)."""
    from .io.atomic import Terminated

    if isinstance(exc, Terminated):
        click.echo(f"quatanim: terminated by {exc.signal_name}", err=True)
        sys.exit(exc.code)
    if isinstance(exc, KeyboardInterrupt):
        click.echo("quatanim: interrupted", err=True)
        sys.exit(130)
    click.echo(f"quatanim: interrupted ({exc})", err=True)  # batch.Interrupted: a signal during a batch
    sys.exit(getattr(exc, "exit_status", 1))


def reports_errors(command: F) -> F:
    """Turn library errors into one stderr line and an exit status; never a traceback."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from .batch import Interrupted
        from .errors import QuatanimError
        from .io.atomic import Terminated

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                warnings.showwarning = _show_warning
                return command(*args, **kwargs)
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise
        except QuatanimError as exc:
            raise _library_error(exc) from None
        except (KeyboardInterrupt, Terminated, Interrupted) as exc:
            _stopped(exc)
        except BrokenPipeError:
            # The reader of our stdout went away (e.g. `| head`); nothing left to report.
            os._exit(1)
        except MemoryError:
            raise CommandError("out of memory: the input or the result is too large for this machine") from None
        except Exception as exc:  # the last line of defence against tracebacks
            if os.environ.get("QUATANIM_DEBUG"):
                raise
            raise CommandError(
                _one_line(f"internal error ({type(exc).__name__}: {exc}); "
                          "please report it, QUATANIM_DEBUG=1 shows the traceback")
            ) from None

    return wrapper  # type: ignore[return-value]


_MAIN_EXAMPLES = """
\b
Examples:
  quatanim resample samples/arm.json -o arm_baked.json --fps 60
  quatanim resample shot.usda -o shot_baked.usdc --method squad
  quatanim inspect samples/top.json
  quatanim plot samples/arm.json -o arm.png --method slerp --method squad
  quatanim schema > quatanim-v1.schema.json
"""


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
             epilog=_MAIN_EXAMPLES)
@click.version_option(__version__, "--version", prog_name="quatanim", message="%(prog)s %(version)s")
def main() -> None:
    """Resample and reduce quaternion keyframe animation (JSON, USD, glTF, BVH) with exact interpolation.

    Quaternions are (w, x, y, z) with the Hamilton product; times are in time codes.
    Run `quatanim COMMAND --help` for a command's options.
    """


def _apply(command: F, *decorators: Callable[[F], F]) -> F:
    for decorator in reversed(decorators):
        command = decorator(command)
    return command


def _rotation_format(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is None or value == "quat":
        return None
    from . import euler
    from .errors import OptionError

    try:
        euler.parse_rotation_format(value)
    except OptionError as exc:
        raise click.BadParameter(_lower_first(_as_flags(exc.message))) from None
    return value


def grid_options(command: F) -> F:
    """The time grid and interpolation: --fps, --step, --start, --end, --method, --extrapolate, --translation."""
    return _apply(
        command,
        click.option("--fps", type=float, help="Samples per second: a step of time_codes_per_second / FPS."),
        click.option("--step", type=float,
                     help="Grid step in time codes (default 1, or one frame for USD with framesPerSecond)."),
        click.option("--start", type=float,
                     help="First sample time (default: the earliest key, or the stage's start)."),
        click.option("--end", type=float, help="Last sample time (default: the latest key, or the stage's end)."),
        click.option("--method", type=click.Choice(METHODS),
                     help="Rotation interpolation (default: each track's own, as `quatanim reduce` records it in "
                          "JSON, else slerp)."),
        click.option("--extrapolate", type=click.Choice(EXTRAPOLATIONS), default=EXTRAPOLATIONS[0],
                     show_default=True, help="Outside a track's keys: hold the ends, loop, or refuse."),
        click.option("--translation", type=click.Choice(TRANSLATION_MODES), default=TRANSLATION_MODES[0],
                     show_default=True, help="Translation and scale interpolation."),
        click.option("--keep-end/--no-keep-end", default=None,
                     help="Add one last sample at END when it is off the grid (the end pose), or keep the grid "
                          "strictly uniform. Default: keep it, except for BVH output (one fixed frame time)."),
    )


def selection_options(command: F) -> F:
    """Which tracks and clips: --track, --animation."""
    return _apply(
        command,
        click.option("--track", "tracks", multiple=True, metavar="PATTERN",
                     help="Only this track (an exact name) or tracks matching this glob; repeatable."),
        click.option("--animation", "animations", multiple=True, metavar="NAME|INDEX",
                     help="Files with several clips (glTF): the clip to read, by name or index; repeatable "
                          "(default into glTF: every clip; into other formats it is needed)."),
    )


def output_options(command: F) -> F:
    """Where and how results are written: -o, --output-dir, --format, --rotation-format, --override."""
    return _apply(
        command,
        click.option("-o", "--output", "output_path", type=click.Path(allow_dash=True),
                     help="Output file; its suffix picks the format. '-' writes JSON to stdout."),
        click.option("--output-dir", type=click.Path(file_okay=False),
                     help="Batch: write each INPUT into this folder under its own name."),
        click.option("--format", "output_format", type=click.Choice(io.format_names(), case_sensitive=False),
                     help="Output format, overriding the suffix (e.g. usda for -o -, or for --output-dir)."),
        click.option("--rotation-format", callback=_rotation_format, metavar="quat|euler:ORDER[:degrees|radians]",
                     help="JSON output: quaternions (default) or unwrapped Euler angles, in degrees unless "
                          "':radians' is added, e.g. euler:XYZ."),
        click.option("--override", is_flag=True,
                     help="USD to USD: write an over layer that sublayers the input, not a flattened copy."),
        click.option("--angular-velocity", is_flag=True,
                     help="JSON output: each rotating track also gets `angular_velocities`, rad/s per sample."),
    )


def batch_options(command: F) -> F:
    """Batch runs: --jobs, --quiet, --shard, --report, --scheduler."""
    return _apply(
        command,
        click.option("-j", "--jobs", type=click.IntRange(min=1), default=1, show_default=True,
                     help="Batch: inputs processed in parallel processes."),
        click.option("-q", "--quiet", is_flag=True, help="No progress bar, and no notes or report on stderr."),
        click.option("--shard", metavar="I/N",
                     help="Batch: only the inputs whose position in the sorted input list, modulo N, is I "
                          "(for farms)."),
        click.option("--report", "report_path", type=click.Path(allow_dash=True), metavar="FILE",
                     help="Batch: write one JSON line per input (input, output, status, message, tracks, keys, "
                          "samples, seconds)."),
        click.option("--scheduler", metavar="ADDRESS",
                     help="Batch: run each input as a task on this Dask scheduler (e.g. tcp://10.0.0.5:8786); "
                          "paths must be visible to its workers. Needs quatanim[distributed]."),
    )


def _settings(options: dict[str, Any]) -> Any:
    """`pipeline.Settings` from the shared options (validated there, so Python callers get the same rules)."""
    from .pipeline import Settings

    writer_options: dict[str, Any] = {}
    if options.get("rotation_format"):
        writer_options["rotation_format"] = options["rotation_format"]
    if options.get("override"):
        writer_options["override"] = True
    return Settings(
        step=options["step"], fps=options["fps"], start=options["start"], end=options["end"],
        method=options["method"], extrapolate=options["extrapolate"], translation=options["translation"],
        tracks=tuple(options["tracks"]), output_format=options["output_format"], writer_options=writer_options,
        animations=tuple(options["animations"]), keep_end=options["keep_end"],
        angular_velocity=options["angular_velocity"],
    )


def _check_targets(targets: list[str], output_format: str | None, writer_options: dict[str, Any]) -> None:
    """Refuse, before any work, outputs that cannot take the options given (exit 2)."""
    click_ctx = click.get_current_context(silent=True)
    if click_ctx is not None and click_ctx.params.get("angular_velocity"):
        writer_options = {**writer_options, "angular_velocities": True}
    for target in targets:
        if target != io.STDIO:
            io.check_output(target, format=output_format)  # a folder, a missing folder: exit 1, naming it
        fmt, suffix = io.find_format(target, output_format)
        if target == io.STDIO and suffix in fmt.binary:
            raise click.UsageError(f"{suffix[1:]} is a binary format and cannot be written to standard output; "
                                   f"give -o FILE{suffix}")
        for option in writer_options:
            if option not in fmt.writer_options:
                takers = " or ".join(f.label for f in io.FORMATS if option in f.writer_options)
                raise click.UsageError(f"{FLAGS[option]} applies to {takers} output only")
        if writer_options.get("override") and suffix == ".usdz":
            raise click.UsageError("--override writes a layer over the input; it cannot be packaged as .usdz")


@main.command(epilog=_RESAMPLE_EXAMPLES)
@click.argument("input_paths", metavar="INPUT...", nargs=-1, required=True, type=click.Path(allow_dash=True))
@output_options
@grid_options
@selection_options
@batch_options
@reports_errors
def resample(input_paths: tuple[str, ...], output_path: str | None, output_dir: str | None, jobs: int, quiet: bool,
             shard: str | None, report_path: str | None, scheduler: str | None, **options: Any) -> None:
    """Resample each INPUT's tracks on one time grid and write the result.

    The grid is START + k*STEP up to END, shared by every track. Keys are
    hemisphere-corrected first, so every output is sign-continuous. With one
    INPUT, give -o; with several, give --output-dir (a failing input is
    reported and the others go on; the exit status is 1 if any failed).
    """
    if options["fps"] is not None and options["step"] is not None:
        raise click.UsageError("--fps and --step are mutually exclusive")
    if (output_path is None) == (output_dir is None):
        raise click.UsageError("give exactly one of -o/--output and --output-dir")
    if output_path is not None and len(input_paths) > 1:
        raise click.UsageError("several inputs need --output-dir, not -o")
    settings = _settings(options)  # refuses bad options before any file is touched
    batch = BatchOptions(jobs, quiet, shard, report_path, scheduler, "resampling")
    from . import pipeline

    if output_path is not None:
        if batch.shard or batch.report or batch.scheduler:
            raise click.UsageError("--shard, --report and --scheduler apply to batch mode (--output-dir)")
        _check_targets([output_path], settings.output_format, settings.writer_options)
        summary = pipeline.resample_file(input_paths[0], output_path, settings)
        if summary.status == "unchanged":
            click.echo(f"quatanim: {input_paths[0]}: no animation; written unchanged", err=True)
    elif output_dir is not None:
        _run_batch(pipeline.resample_file, input_paths, output_dir, settings, batch)


@dataclass(frozen=True)
class BatchOptions:
    """How a batch runs: the flags shared by batch commands."""

    jobs: int = 1
    quiet: bool = False
    shard: str | None = None
    report: str | None = None
    scheduler: str | None = None
    label: str = "working"


def _run_batch(job: Callable[..., Any], input_paths: Sequence[str], output_dir: str, settings: Any,
               options: BatchOptions) -> None:
    """Pair inputs with outputs, run them locally or on a cluster, report, and exit 1 if any failed."""
    from . import batch

    tasks = _batch_tasks(input_paths, output_dir, settings, options)
    show = not options.quiet and sys.stderr.isatty() and len(tasks) > 1
    outcomes: list[Any] = []
    with click.progressbar(length=len(tasks), label=options.label, file=sys.stderr, hidden=not show) as bar:
        def done(outcome: Any) -> None:
            outcomes.append(outcome)
            if outcome.failed:
                message = _as_flags(outcome.message or "", _GRID_PARAMETERS)
                click.echo(("\n" if show else "") + f"quatanim: error: {message}", err=True)
            elif outcome.status == "unchanged" and not options.quiet:
                click.echo(("\n" if show else "") + f"quatanim: {outcome.input}: no animation; written unchanged",
                           err=True)
            bar.update(1)

        try:
            if options.scheduler:
                results = batch.run_dask(job, tasks, settings, options.scheduler, done)
            else:
                results = batch.run_local(job, tasks, settings, options.jobs, done)
        except BaseException as exc:
            if options.report:  # what finished is still worth a record, and what did not is named
                batch.write_report(options.report, batch.unfinished(tasks, outcomes, exc))
            raise
    if options.report:
        batch.write_report(options.report, results)
    failures = sum(outcome.failed for outcome in results)
    if failures:
        click.echo(f"quatanim: {failures} of {len(tasks)} inputs failed", err=True)
        sys.exit(1)


def _batch_tasks(input_paths: Sequence[str], output_dir: str, settings: Any, options: BatchOptions) -> list[Any]:
    """This shard's inputs paired with their outputs, every output refused before any work if it cannot be."""
    from . import batch, pipeline

    inputs = list(input_paths)
    if options.shard:
        inputs = batch.select_shard(inputs, *batch.parse_shard(options.shard))
    if options.report and options.report != "-":
        outputs = [target for _, target in pipeline.batch_outputs(inputs, output_dir, settings.output_format,
                                                                   create=False)]
        io.check_report_path(options.report, inputs, outputs, created_folder=output_dir)
    pairs = pipeline.batch_outputs(inputs, output_dir, settings.output_format)
    _check_targets([target for _, target in pairs], settings.output_format, settings.writer_options)
    return [batch.Task(source, target) for source, target in pairs]


def _selected(animation, patterns, input_path):
    """`animation`'s tracks named by `patterns`, refused as `resample` refuses it when none is."""
    from .pipeline import select_tracks

    return select_tracks(animation, patterns, input_path)


@main.command()
@click.argument("input_path", metavar="FILE", type=click.Path(allow_dash=True))
@click.option("--json", "as_json", is_flag=True, help="The report as a JSON document.")
@click.option("--track", "track_patterns", multiple=True, metavar="PATTERN",
              help="Only this track (its exact name) or the tracks matching this glob; repeatable.")
@click.option("--animation", "animations", multiple=True, metavar="NAME|INDEX",
              help="Files with several clips (glTF): the clip to inspect, by name or index; repeatable "
                   "(default: every clip).")
@reports_errors
def inspect(input_path, as_json, track_patterns, animations) -> None:
    """Report FILE's tracks and what is wrong with their keys.

    First the stage's start, end, frames and time codes per second (where the
    file has them), then per track: key count, channels, time range in time
    codes and seconds, hemisphere flips, non-unit keys, the largest step and
    highest angular speed between keys, translation and scale ranges, and
    findings, each with a stable code (in --json: warnings[].code):

    \b
      hold, large-step, sign-flip, non-unit, squad-control,
      non-positive-scale, outside-stage-range

    A file with several clips (glTF) is reported clip by clip (in --json:
    clips[]), as resample and reduce process every clip into a glTF.
    """
    from . import io
    from .inspection import format_report, report, report_clips

    if input_path != io.STDIO and io.find_format(input_path)[0].multi_clip:
        clips = io.load_clips(input_path, animations) or [io.load(input_path)]  # no clip: its reader's refusal
        chosen = [clip.select(track_patterns) if track_patterns else clip for clip in clips]
        if track_patterns and not any(clip.tracks for clip in chosen):
            from .pipeline import no_track_matches

            raise no_track_matches(track_patterns, input_path)
        data = report_clips(chosen, input_path)
    else:
        data = report(_selected(io.load(input_path, animations=animations), track_patterns, input_path), input_path)
    for clip in data.get("clips", [data]):
        for track in clip["tracks"]:
            for finding in track["warnings"]:  # the library names parameters; the CLI shows its flags
                finding["message"] = _as_flags(finding["message"], _GRID_PARAMETERS)
    if as_json:
        import json

        click.echo(json.dumps(data, indent=2))
    else:
        click.echo(format_report(data), nl=False)


@main.command()
@click.argument("input_path", metavar="FILE", type=click.Path(allow_dash=True))
@click.option("-o", "--output", "output_path", required=True, type=click.Path(),
              help="Image file (.png, .svg or .pdf).")
@click.option("--method", "methods", multiple=True, type=click.Choice(METHODS),
              help="Method to draw; repeat it to compare methods on one figure (default slerp).")
@click.option("--track", "track_patterns", multiple=True, metavar="PATTERN",
              help="Only this track (its exact name) or the tracks matching this glob (at most six are drawn); "
                   "repeatable.")
@click.option("--animation", "animations", multiple=True, metavar="NAME|INDEX",
              help="Files with several clips (glTF): the clip to draw, by name or index.")
@click.option("--step", type=click.FloatRange(min=0, min_open=True),
              help="Sample step in time codes (default: fine enough for smooth curves).")
@click.option("--translation", type=click.Choice(TRANSLATION_MODES), default=TRANSLATION_MODES[0], show_default=True,
              help="Translation and scale interpolation.")
@click.option("--width", type=click.IntRange(min=1200), default=1400, show_default=True, help="Pixels.")
@click.option("--height", type=click.IntRange(min=800), default=900, show_default=True, help="Pixels.")
@reports_errors
def plot(input_path, output_path, methods, track_patterns, animations, step, translation, width, height) -> None:
    """Draw FILE's curves over time, keys marked.

    One column per track (at most six), with rows for quaternion components,
    angular speed, translations and scales; repeat --method to compare methods.

    The top axis reads in seconds, the bottom one in time codes. A spike in
    angular speed (such as a --method step jump) is clipped at a robust
    percentile and the clipped samples are marked. Needs matplotlib:
    pip install "quatanim[plot]" (from a clone: pip install ".[plot]").
    """
    from . import io
    from .errors import InvalidDataError, Location, OutputError
    from .io.atomic import atomic_path
    from .plotting import plot as draw

    suffix = output_path.rsplit(".", 1)[-1].lower() if "." in output_path else ""
    if suffix not in ("png", "svg", "pdf"):
        raise click.BadParameter("the image must end in .png, .svg or .pdf", param_hint="-o")
    # The folder as the OS walks to it: abspath would fold `missing/..` away, and the save fail after the work.
    if not os.path.isdir(os.path.dirname(output_path) or "."):
        raise OutputError("the output folder does not exist", Location(path=output_path))
    animation = _selected(io.load(input_path, animations=animations), track_patterns, input_path)
    if not animation.tracks:
        raise InvalidDataError("the file has no track to plot", Location(path=input_path))
    grid = None
    if step is not None:
        def drawable(samples: int) -> None:  # a figure needs no more: refuse before allocating a huge grid
            if samples > _PLOT_MAX_SAMPLES:
                raise click.BadParameter(f"{samples:,} samples per track is more than a figure can show "
                                         f"({_PLOT_MAX_SAMPLES:,} at most); use a larger step", param_hint="--step")

        grid = animation.grid(step=step, check_size=drawable)
    title = "stdin" if input_path == io.STDIO else os.path.basename(input_path)
    hint = "choose tracks with --track NAME or --track 'GLOB' (repeatable)"
    with atomic_path(output_path) as temp:
        left_out = draw(animation, temp, methods or ("slerp",), grid, width, height, title=title,
                        translation=translation, hint=hint)
    if left_out:
        shown = ", ".join(map(repr, left_out[:8])) + (", ..." if len(left_out) > 8 else "")
        click.echo(f"quatanim: warning: drew {len(animation.tracks) - len(left_out)} of {len(animation.tracks)} "
                   f"tracks; left out {shown}; {hint}", err=True)


_PLOT_MAX_SAMPLES = 1_000_000

_REDUCE_EXAMPLES = """
\b
Examples:
  quatanim reduce baked.json -o keys.json
  quatanim reduce mocap.json -o keys.json --max-angle 0.05 --report reduce.json
  quatanim reduce shot.usda -o shot_keys.usda --max-distance 0.001
  quatanim reduce baked.json -o keys.json --method squad --quiet
  quatanim reduce mocap.bvh -o keys.glb --method cubicspline
"""


def _tolerance_flag(ctx, param, value: float) -> float:
    if not (value >= 0 and value != float("inf")):  # NaN fails every comparison
        raise click.BadParameter(f"expected a finite number >= 0, got {value}")
    return value


@main.command("reduce", epilog=_REDUCE_EXAMPLES)
@click.argument("input_paths", metavar="INPUT...", nargs=-1, required=True, type=click.Path(allow_dash=True))
@click.option("-o", "--output", "output_path", type=click.Path(allow_dash=True),
              help="Output file; its suffix picks the format. '-' writes JSON to stdout.")
@click.option("--output-dir", type=click.Path(file_okay=False),
              help="Batch: write each INPUT into this folder under its own name.")
@click.option("--format", "output_format", type=click.Choice(io.format_names(), case_sensitive=False),
              help="Output format, overriding the suffix (e.g. usda for -o -, or for --output-dir).")
@click.option("--max-angle", type=float, default=0.01, show_default=True, callback=_tolerance_flag,
              help="Largest rotation error at any input key, in degrees.")
@click.option("--max-distance", type=float, default=1e-4, show_default=True, callback=_tolerance_flag,
              help="Largest translation error (Euclidean), in the file's units.")
@click.option("--max-scale", type=float, default=1e-4, show_default=True, callback=_tolerance_flag,
              help="Largest scale error, per axis.")
@click.option("--method", type=click.Choice(REDUCE_CHOICES), default=REDUCE_METHODS[0], show_default=True,
              help="How the kept keys will be interpolated (USD: slerp; glTF: slerp, step or cubicspline, "
                   "glTF's CUBICSPLINE with tangents chosen by quatanim).")
@selection_options
@batch_options
@reports_errors
def reduce_command(input_paths: tuple[str, ...], output_path: str | None, output_dir: str | None,
                   output_format: str | None, max_angle: float, max_distance: float, max_scale: float, method: str,
                   tracks: tuple[str, ...], animations: tuple[str, ...], jobs: int, quiet: bool, shard: str | None,
                   report_path: str | None, scheduler: str | None) -> None:
    """Keep the fewest of INPUT's keys that stay within the error bound, and write them.

    At every input key time, the kept keys interpolated with --method stay
    within --max-angle of the input rotation, --max-distance of the
    translation and --max-scale of the scale (translations and scales are
    linear; with cubicspline, glTF's CUBICSPLINE for every channel, with
    tangents chosen by quatanim and the bound checked on the curve as glTF
    stores it). Kept keys are input keys, unchanged; the first and last are kept,
    and a track that never leaves the bound of its first key becomes that key.
    The result is checked against every input key before it is written.
    With one INPUT and -o, the per-track report goes to stderr and --report
    writes it as one JSON document; with --output-dir, INPUTs run as a batch
    (as for resample) and --report writes one JSON line per input.
    """
    import math

    from .reduction import ReduceSettings, reduce_job

    if (output_path is None) == (output_dir is None):
        raise click.UsageError("give exactly one of -o/--output and --output-dir")
    if output_path is not None and len(input_paths) > 1:
        raise click.UsageError("several inputs need --output-dir, not -o")
    settings = ReduceSettings(math.radians(max_angle), max_distance, max_scale, method, tuple(tracks),
                              tuple(animations), output_format)
    if output_dir is not None:
        from . import pipeline

        for _, target in pipeline.batch_outputs(input_paths, output_dir, output_format, create=False):
            _check_reduce_method(target, method, output_format)
        _run_batch(reduce_job, input_paths, output_dir, settings,
                   BatchOptions(jobs, quiet, shard, report_path, scheduler, "reducing"))
        return
    if shard or scheduler:
        raise click.UsageError("--shard and --scheduler apply to batch mode (--output-dir)")
    if output_path is None:  # not reached: exactly one of -o and --output-dir was checked above
        raise click.UsageError("give exactly one of -o/--output and --output-dir")
    _reduce_one(input_paths[0], output_path, settings, quiet, report_path)


def _reduce_one(input_path: str, output_path: str, settings: Any, quiet: bool, report_path: str | None) -> None:
    """One input: the per-track report on stderr, and as one JSON document in --report."""
    import json

    from .reduction import format_report, reduce_file

    _check_reduce_method(output_path, settings.method, settings.output_format)
    _check_targets([output_path], settings.output_format, {})  # binary to stdout: exit 2, as for resample
    if report_path == io.STDIO and output_path == io.STDIO:
        raise click.UsageError("-o - and --report - would both write to standard output; send one to a file")
    if report_path and report_path != io.STDIO:
        io.check_report_path(report_path, [input_path], [output_path])
    result = reduce_file(input_path, output_path, max_angle=settings.max_angle, max_distance=settings.max_distance,
                         max_scale=settings.max_scale, method=settings.method, tracks=settings.tracks,
                         animations=settings.animations, output_format=settings.output_format)
    if not quiet:
        click.echo(format_report(result), err=True, nl=False)
    if report_path:
        from .io.atomic import atomic_path

        document = json.dumps({"input": input_path, "output": output_path, **result.as_dict()}, indent=2) + "\n"
        if report_path == io.STDIO:
            click.echo(document, nl=False)
            return
        with atomic_path(report_path) as temp, open(temp, "w", encoding="utf-8") as handle:
            handle.write(document)


def _check_reduce_method(output_path: str, method: str, output_format: str | None = None) -> None:
    """A method the output format cannot represent is a flag error (exit 2), before any work."""
    from .errors import UnsupportedFormatError
    from .reduction import check_output_method

    try:
        check_output_method(output_path, method, output_format)
    except UnsupportedFormatError as exc:
        ctx = click.get_current_context(silent=True)
        given = ctx is not None and ctx.get_parameter_source("method") is not click.core.ParameterSource.DEFAULT
        # Blame the flag the user gave: --method, or else the output (the default method does not fit it).
        raise click.BadParameter(exc.message, param_hint="--method" if given else "-o/--output") from None


@main.command()
@reports_errors
def schema() -> None:
    """Print the JSON Schema of the quatanim keyframe format."""
    from .io import jsonio

    click.echo(jsonio.schema(), nl=False)


if __name__ == "__main__":  # pragma: no cover
    main(prog_name="quatanim")
