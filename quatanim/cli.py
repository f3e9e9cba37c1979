"""The ``quatanim`` command line: parse options, call the library, map errors to exit codes.

Exit status: 0 on success; 1 for bad or unreadable input and unwritable
output (one line on stderr, ``quatanim: error: FILE: where: what``); 2 for bad
flags (click's usage errors); 130 when interrupted.
"""

from __future__ import annotations

import functools
import os
import sys
import warnings
from dataclasses import dataclass

import click

from ._version import __version__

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


class CommandError(click.ClickException):
    """A failure to report as ``quatanim: error: ...`` with exit status 1."""

    exit_code = 1

    def show(self, file=None) -> None:
        click.echo(f"quatanim: error: {self.format_message()}", err=True)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    click.echo(f"quatanim: warning: {_one_line(message)}", err=True)


def reports_errors(command):
    """Turn library errors into one stderr line and an exit status; never a traceback."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        from .batch import Interrupted
        from .errors import OptionError, QuatanimError
        from .timegrid import GridError

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                warnings.showwarning = _show_warning
                return command(*args, **kwargs)
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise
        except GridError as exc:
            raise click.BadParameter(str(exc), param_hint=exc.option) from None
        except OptionError as exc:
            raise click.BadParameter(exc.message, param_hint=f"--{exc.parameter}" if exc.parameter else None) from None
        except QuatanimError as exc:
            raise CommandError(_one_line(exc)) from None
        except KeyboardInterrupt:
            click.echo("quatanim: interrupted", err=True)
            sys.exit(130)
        except Interrupted as exc:
            click.echo(f"quatanim: interrupted ({exc})", err=True)
            sys.exit(exc.exit_status)
        except BrokenPipeError:
            # The reader of our stdout went away (e.g. `| head`); nothing left to report.
            os._exit(1)
        except MemoryError:
            raise CommandError("out of memory; use a larger --step or fewer tracks") from None
        except Exception as exc:  # noqa: BLE001 - the last line of defence against tracebacks
            if os.environ.get("QUATANIM_DEBUG"):
                raise
            raise CommandError(
                _one_line(f"internal error ({type(exc).__name__}: {exc}); "
                          "please report it, QUATANIM_DEBUG=1 shows the traceback")
            ) from None

    return wrapper


def batch_options(command):
    """The flags that spread a batch over shards and machines and record what happened."""
    command = click.option(
        "--scheduler", metavar="ADDRESS",
        help="Batch: run each input as a task on this Dask scheduler (e.g. tcp://10.0.0.5:8786); "
             "paths must be visible to its workers. Needs quatanim[distributed].")(command)
    command = click.option(
        "--report", "report_path", type=click.Path(allow_dash=True), metavar="FILE",
        help="Batch: write one JSON line per input (input, output, status, message, tracks, keys, samples, "
             "seconds).")(command)
    command = click.option(
        "--shard", metavar="I/N",
        help="Batch: only the inputs whose position in the sorted input list, modulo N, is I (for farms).")(command)
    return command


_MAIN_EXAMPLES = """
\b
Examples:
  quatanim resample samples/arm.json -o arm_baked.json --fps 60
  quatanim resample shot.usda -o shot_baked.usdc --method squad
  quatanim inspect samples/top.json
  quatanim plot samples/arm.json -o arm.png --method slerp --method squad
  quatanim schema > quatanim-v1.schema.json
"""


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
             epilog=_MAIN_EXAMPLES)
@click.version_option(__version__, "--version", prog_name="quatanim", message="%(prog)s %(version)s")
def main() -> None:
    """Resample quaternion keyframe animation (JSON or USD) with exact SLERP and SQUAD.

    Quaternions are (w, x, y, z) with the Hamilton product; times are in time codes.
    Run `quatanim COMMAND --help` for a command's options.
    """


def _rotation_format(ctx, param, value: str | None) -> str | None:
    if value is None or value == "quat":
        return None
    from . import euler

    try:
        euler.parse_rotation_format(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


@main.command(epilog=_RESAMPLE_EXAMPLES)
@click.argument("input_paths", metavar="INPUT...", nargs=-1, required=True, type=click.Path(allow_dash=True))
@click.option("-o", "--output", "output_path", type=click.Path(allow_dash=True),
              help="Output file; its suffix picks the format. '-' writes JSON to stdout.")
@click.option("--output-dir", type=click.Path(file_okay=False),
              help="Batch: write each INPUT into this folder under its own name.")
@click.option("--fps", type=float, help="Samples per second: a step of time_codes_per_second / FPS.")
@click.option("--step", type=float, help="Grid step in time codes (default 1, or one frame for USD with framesPerSecond).")
@click.option("--start", type=float, help="First sample time (default: the earliest key, or the stage's start).")
@click.option("--end", type=float, help="Last sample time (default: the latest key, or the stage's end).")
@click.option("--method", type=click.Choice(["slerp", "squad", "nlerp", "step"]), default="slerp",
              show_default=True, help="Rotation interpolation.")
@click.option("--extrapolate", type=click.Choice(["hold", "cycle", "error"]), default="hold",
              show_default=True, help="Outside a track's keys: hold the ends, loop, or refuse.")
@click.option("--translation", type=click.Choice(["linear", "cubic"]), default="linear",
              show_default=True, help="Translation interpolation.")
@click.option("--rotation-format", callback=_rotation_format, metavar="quat|euler:ORDER[:radians]",
              help="JSON output: quaternions (default) or unwrapped Euler angles, e.g. euler:XYZ.")
@click.option("--track", "track_patterns", multiple=True, metavar="PATTERN",
              help="Only tracks whose name matches this glob; repeatable.")
@click.option("--override", is_flag=True,
              help="USD to USD: write an over layer that sublayers the input, not a flattened copy.")
@click.option("--format", "output_format", type=click.Choice(["json", "usda", "usdc", "usd", "usdz"]),
              help="Output format, overriding the suffix (e.g. usda for -o -, or for --output-dir).")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Batch: inputs resampled in parallel processes.")
@click.option("-q", "--quiet", is_flag=True, help="Batch: no progress bar.")
@batch_options
@reports_errors
def resample(input_paths, output_path, output_dir, fps, step, start, end, method, extrapolate, translation,
             rotation_format, track_patterns, override, output_format, jobs, quiet, shard, report_path,
             scheduler) -> None:
    """Resample each INPUT's tracks on one time grid and write the result.

    The grid is START + k*STEP up to END, shared by every track. Keys are
    hemisphere-corrected first, so every output is sign-continuous. With one
    INPUT, give -o; with several, give --output-dir (a failing input is
    reported and the others go on; the exit status is 1 if any failed).
    """
    from . import io, pipeline, timegrid

    if fps is not None and step is not None:
        raise click.UsageError("--fps and --step are mutually exclusive.")
    if (output_path is None) == (output_dir is None):
        raise click.UsageError("Give exactly one of -o/--output and --output-dir.")
    if output_path is not None and len(input_paths) > 1:
        raise click.UsageError("Several inputs need --output-dir, not -o.")
    # Refuse bad grid flags before touching any file.
    timegrid.resolve_step(24.0, step=step, fps=fps)
    timegrid.check_range(start, end)
    if output_path is not None:
        is_json = io.format_module(output_path, output_format).__name__.endswith("jsonio")
    else:
        is_json = output_format == "json" or (output_format is None and all(
            p == io.STDIO or p.lower().endswith(".json") for p in input_paths))
    if rotation_format and not is_json:
        raise click.UsageError("--rotation-format applies to JSON output only.")
    if override and is_json:
        raise click.UsageError("--override applies to USD output only.")
    if override and ((output_path or "").lower().endswith(".usdz") or output_format == "usdz"):
        raise click.UsageError("--override writes a layer over the input; it cannot be packaged as .usdz.")
    options = {"rotation_format": rotation_format} if rotation_format else {}
    if override:
        options["override"] = True
    settings = pipeline.Settings(step, fps, start, end, method, extrapolate, translation, tuple(track_patterns),
                                 output_format, options)
    if output_path is not None:
        if shard or report_path or scheduler:
            raise click.UsageError("--shard, --report and --scheduler apply to batch mode (--output-dir).")
        summary = pipeline.resample_file(input_paths[0], output_path, settings)
        if summary.status == "unchanged":
            click.echo(f"quatanim: {input_paths[0]}: no animation; written unchanged", err=True)
        return
    _run_batch(pipeline.resample_file, input_paths, output_dir, output_format, settings,
               BatchOptions(jobs, quiet, shard, report_path, scheduler, "resampling"))


@dataclass(frozen=True)
class BatchOptions:
    """How a batch runs: the flags shared by batch commands."""

    jobs: int = 1
    quiet: bool = False
    shard: str | None = None
    report: str | None = None
    scheduler: str | None = None
    label: str = "working"


def _run_batch(job, input_paths, output_dir, output_format, settings, options: BatchOptions) -> None:
    """Pair inputs with outputs, run them locally or on a cluster, report, and exit 1 if any failed."""
    from . import batch, pipeline

    inputs = list(input_paths)
    if options.shard:
        inputs = batch.select_shard(inputs, *batch.parse_shard(options.shard))
    if options.report and options.report != "-":
        from .io import check_report_path

        check_report_path(options.report)
    pairs = pipeline.batch_outputs(inputs, output_dir, output_format)
    tasks = [batch.Task(source, target) for source, target in pairs]
    show = not options.quiet and sys.stderr.isatty() and len(tasks) > 1
    outcomes: list = []
    with click.progressbar(length=len(tasks), label=options.label, file=sys.stderr, hidden=not show) as bar:
        def done(outcome) -> None:
            outcomes.append(outcome)
            if outcome.failed:
                click.echo(("\n" if show else "") + f"quatanim: error: {outcome.message}", err=True)
            elif outcome.status == "unchanged" and not options.quiet:
                click.echo(("\n" if show else "") + f"quatanim: {outcome.input}: no animation; written unchanged",
                           err=True)
            bar.update(1)

        try:
            if options.scheduler:
                results = batch.run_dask(job, tasks, settings, options.scheduler, done)
            else:
                results = batch.run_local(job, tasks, settings, options.jobs, done)
        except BaseException:
            if options.report:  # what finished is still worth a record
                batch.write_report(options.report, outcomes)
            raise
    if options.report:
        batch.write_report(options.report, results)
    failures = sum(outcome.failed for outcome in results)
    if failures:
        click.echo(f"quatanim: {failures} of {len(tasks)} inputs failed", err=True)
        sys.exit(1)


def _selected(animation, patterns, input_path):
    """`animation`'s tracks named by `patterns`, refused as `resample` refuses it when none is."""
    from .errors import Location, QuatanimError

    if not patterns:
        return animation
    animation = animation.select(patterns)
    if not animation.tracks:
        raise QuatanimError(f"no track matches {', '.join(map(repr, patterns))}", Location(path=input_path))
    return animation


@main.command()
@click.argument("input_path", metavar="FILE", type=click.Path(allow_dash=True))
@click.option("--json", "as_json", is_flag=True, help="The report as a JSON document.")
@click.option("--track", "track_patterns", multiple=True, metavar="PATTERN",
              help="Only this track (its exact name) or the tracks matching this glob; repeatable.")
@reports_errors
def inspect(input_path, as_json, track_patterns) -> None:
    """Report FILE's tracks and what is wrong with their keys.

    First the stage's start, end, frames and time codes per second (where the
    file has them), then per track: key count, channels, time range in time
    codes and seconds, hemisphere flips, non-unit keys, the largest step and
    highest angular speed between keys, translation and scale ranges, and
    findings, each with a stable code (in --json: warnings[].code):

    \b
      hold, large-step, sign-flip, non-unit, squad-control,
      non-positive-scale, outside-stage-range
    """
    from . import io
    from .inspection import format_report, report

    animation = _selected(io.load(input_path), track_patterns, input_path)
    data = report(animation, input_path)
    if as_json:
        import json

        click.echo(json.dumps(data, indent=2))
    else:
        click.echo(format_report(data), nl=False)


@main.command()
@click.argument("input_path", metavar="FILE", type=click.Path(allow_dash=True))
@click.option("-o", "--output", "output_path", required=True, type=click.Path(),
              help="Image file (.png, .svg or .pdf).")
@click.option("--method", "methods", multiple=True, type=click.Choice(["slerp", "squad", "nlerp", "step"]),
              help="Method to draw; repeat it to compare methods on one figure (default slerp).")
@click.option("--track", "track_patterns", multiple=True, metavar="PATTERN",
              help="Only this track (its exact name) or the tracks matching this glob (at most six are drawn); "
                   "repeatable.")
@click.option("--step", type=float, help="Sample step in time codes (default: fine enough for smooth curves).")
@click.option("--translation", type=click.Choice(["linear", "cubic"]), default="linear", show_default=True,
              help="Translation and scale interpolation.")
@click.option("--width", type=click.IntRange(min=1200), default=1400, show_default=True, help="Pixels.")
@click.option("--height", type=click.IntRange(min=800), default=900, show_default=True, help="Pixels.")
@reports_errors
def plot(input_path, output_path, methods, track_patterns, step, translation, width, height) -> None:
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
    if not os.path.isdir(os.path.dirname(os.path.abspath(output_path))):
        raise OutputError("the output folder does not exist", Location(path=output_path))
    animation = _selected(io.load(input_path), track_patterns, input_path)
    if not animation.tracks:
        raise InvalidDataError("the file has no track to plot", Location(path=input_path))
    grid = animation.grid(step=step) if step else None
    title = "stdin" if input_path == io.STDIO else os.path.basename(input_path)
    hint = "choose tracks with --track NAME or --track 'GLOB' (repeatable)"
    with atomic_path(output_path) as temp:
        left_out = draw(animation, temp, methods or ("slerp",), grid, width, height, title=title,
                        translation=translation, hint=hint)
    if left_out:
        shown = ", ".join(map(repr, left_out[:8])) + (", ..." if len(left_out) > 8 else "")
        click.echo(f"quatanim: warning: drew {len(animation.tracks) - len(left_out)} of {len(animation.tracks)} "
                   f"tracks; left out {shown}; {hint}", err=True)


@main.command()
@reports_errors
def schema() -> None:
    """Print the JSON Schema of the quatanim keyframe format."""
    from .io import jsonio

    click.echo(jsonio.schema(), nl=False)


if __name__ == "__main__":  # pragma: no cover
    main(prog_name="quatanim")
