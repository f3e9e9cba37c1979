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
        from .errors import QuatanimError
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
        except QuatanimError as exc:
            raise CommandError(_one_line(exc)) from None
        except KeyboardInterrupt:
            click.echo("quatanim: interrupted", err=True)
            sys.exit(130)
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
@click.option("--method", type=click.Choice(["slerp", "squad", "nlerp", "step"]),
              help="Rotation interpolation (default: each track's recorded interpolation, else slerp).")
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
@reports_errors
def resample(input_paths, output_path, output_dir, fps, step, start, end, method, extrapolate, translation,
             rotation_format, track_patterns, override, output_format, jobs, quiet) -> None:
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
        pipeline.resample_file(input_paths[0], output_path, settings)
        return
    pairs = pipeline.batch_outputs(input_paths, output_dir, output_format)
    show = not quiet and sys.stderr.isatty() and len(pairs) > 1
    failures = []
    with click.progressbar(length=len(pairs), label="resampling", file=sys.stderr,
                           hidden=not show) as bar:
        def done(source: str, message: str | None) -> None:
            if message is not None:
                failures.append(message)
                click.echo(("\n" if show else "") + f"quatanim: error: {message}", err=True)
            bar.update(1)

        pipeline.resample_many(pairs, settings, jobs, done)
    if failures:
        click.echo(f"quatanim: {len(failures)} of {len(pairs)} inputs failed", err=True)
        sys.exit(1)


@main.command()
@click.argument("input_path", metavar="FILE", type=click.Path(allow_dash=True))
@click.option("--json", "as_json", is_flag=True, help="The report as a JSON document.")
@click.option("--track", "track_patterns", multiple=True, metavar="PATTERN", help="Only matching tracks; repeatable.")
@reports_errors
def inspect(input_path, as_json, track_patterns) -> None:
    """Report FILE's tracks and what is wrong with their keys.

    Per track: key count, time range in time codes and seconds, channels,
    hemisphere flips, non-unit keys, the largest step and highest angular
    speed between keys, and warnings for near half turns and duplicate keys.
    """
    from . import io
    from .inspection import format_report, report

    animation = io.load(input_path)
    if track_patterns:
        animation = animation.select(track_patterns)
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
              help="Only matching tracks (at most six are drawn); repeatable.")
@click.option("--step", type=float, help="Sample step in time codes (default: fine enough for smooth curves).")
@click.option("--width", type=click.IntRange(min=1200), default=1400, show_default=True, help="Pixels.")
@click.option("--height", type=click.IntRange(min=800), default=900, show_default=True, help="Pixels.")
@reports_errors
def plot(input_path, output_path, methods, track_patterns, step, width, height) -> None:
    """Draw FILE's quaternion components and angular speed over time, keys marked.

    Needs matplotlib: pip install 'quatanim[plot]'.
    """
    from . import io
    from .errors import Location, OutputError
    from .io.atomic import atomic_path
    from .plotting import plot as draw

    suffix = output_path.rsplit(".", 1)[-1].lower() if "." in output_path else ""
    if suffix not in ("png", "svg", "pdf"):
        raise click.BadParameter("the image must end in .png, .svg or .pdf", param_hint="-o")
    if not os.path.isdir(os.path.dirname(os.path.abspath(output_path))):
        raise OutputError("the output folder does not exist", Location(path=output_path))
    animation = io.load(input_path)
    if track_patterns:
        animation = animation.select(track_patterns)
        if not animation.tracks:
            raise CommandError(f"{input_path}: no track matches {', '.join(map(repr, track_patterns))}")
    grid = animation.grid(step=step) if step else None
    with atomic_path(output_path) as temp:
        draw(animation, temp, methods or ("slerp",), grid, width, height)


_REDUCE_EXAMPLES = """
\b
Examples:
  quatanim reduce baked.json -o keys.json
  quatanim reduce mocap.json -o keys.json --max-angle 0.05 --report reduce.json
  quatanim reduce shot.usda -o shot_keys.usda --max-distance 0.001
  quatanim reduce baked.json -o keys.json --method squad --quiet
"""


def _tolerance_flag(ctx, param, value: float) -> float:
    if not (value >= 0 and value != float("inf")):  # NaN fails every comparison
        raise click.BadParameter(f"expected a finite number >= 0, got {value}")
    return value


@main.command("reduce", epilog=_REDUCE_EXAMPLES)
@click.argument("input_path", metavar="INPUT", type=click.Path(allow_dash=True))
@click.option("-o", "--output", "output_path", required=True, type=click.Path(allow_dash=True),
              help="Output file; its suffix picks the format. '-' writes JSON to stdout.")
@click.option("--max-angle", type=float, default=0.01, show_default=True, callback=_tolerance_flag,
              help="Largest rotation error at any input key, in degrees.")
@click.option("--max-distance", type=float, default=1e-4, show_default=True, callback=_tolerance_flag,
              help="Largest translation error (Euclidean), in the file's units.")
@click.option("--max-scale", type=float, default=1e-4, show_default=True, callback=_tolerance_flag,
              help="Largest scale error, per axis.")
@click.option("--method", type=click.Choice(["slerp", "squad", "step"]), default="slerp", show_default=True,
              help="How the kept keys will be interpolated (USD: slerp; glTF: slerp or step).")
@click.option("--track", "track_patterns", multiple=True, metavar="PATTERN",
              help="Only tracks whose name matches this glob; repeatable.")
@click.option("--animation", "animations", multiple=True, metavar="NAME",
              help="Multi-clip input (glTF): the clip to reduce, by name or index.")
@click.option("-q", "--quiet", is_flag=True, help="No report on stderr.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False),
              help="Also write the report as JSON to this file.")
@reports_errors
def reduce_command(input_path, output_path, max_angle, max_distance, max_scale, method, track_patterns, animations,
                   quiet, report_path) -> None:
    """Keep the fewest of INPUT's keys that stay within the error bound, and write them.

    At every input key time, the kept keys interpolated with --method stay
    within --max-angle of the input rotation, --max-distance of the
    translation and --max-scale of the scale (translations and scales are
    linear). Kept keys are input keys, unchanged; the first and last are kept,
    and a track that never leaves the bound of its first key becomes that key.
    The result is checked against every input key before it is written.
    """
    import json
    import math

    from .errors import UnsupportedFormatError
    from .reduce import check_output_method, format_report, reduce_file

    try:
        check_output_method(output_path, method)
    except UnsupportedFormatError as exc:
        raise click.BadParameter(exc.message, param_hint="--method") from None
    if report_path and not os.path.isdir(os.path.dirname(os.path.abspath(report_path))):
        from .errors import Location, OutputError

        raise OutputError("the report's folder does not exist", Location(path=report_path))
    result = reduce_file(input_path, output_path, max_angle=math.radians(max_angle), max_distance=max_distance,
                         max_scale=max_scale, method=method, tracks=tuple(track_patterns),
                         animations=tuple(animations))
    if not quiet:
        click.echo(format_report(result), err=True, nl=False)
    if report_path:
        from .io.atomic import atomic_path

        with atomic_path(report_path) as temp, open(temp, "w", encoding="utf-8") as handle:
            json.dump({"input": input_path, "output": output_path, **result.as_dict()}, handle, indent=2)
            handle.write("\n")


@main.command()
@reports_errors
def schema() -> None:
    """Print the JSON Schema of the quatanim keyframe format."""
    from .io import jsonio

    click.echo(jsonio.schema(), nl=False)


if __name__ == "__main__":  # pragma: no cover
    main(prog_name="quatanim")
