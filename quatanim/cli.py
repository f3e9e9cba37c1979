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

import click

from . import io
from ._version import __version__
from .choices import EXTRAPOLATIONS, METHODS, TRANSLATION_MODES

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
"""

#: Library parameter -> the flag that sets it. The library names parameters in
#: its messages (`step`); the CLI shows its own flags instead.
FLAGS = {
    "step": "--step", "fps": "--fps", "start": "--start", "end": "--end", "method": "--method",
    "extrapolate": "--extrapolate", "translation": "--translation", "rotation_format": "--rotation-format",
    "tracks": "--track", "animations": "--animation", "output_format": "--format", "override": "--override",
}
_PARAMETER = re.compile(r"`(\w+)`")


def _lower_first(text: str) -> str:
    """Messages start lower-case after ``quatanim: error:``, but acronyms (USD) stay."""
    if text[:1].isupper() and not text[1:2].isupper():
        return text[0].lower() + text[1:]
    return text


# Data errors name fields in backquotes too (`tracks`, `times`); only these
# parameter names can never be a field, so only they become flags there.
_GRID_PARAMETERS = ("step", "fps", "start", "end")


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


def reports_errors(command: F) -> F:
    """Turn library errors into one stderr line and an exit status; never a traceback."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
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
        except KeyboardInterrupt:
            click.echo("quatanim: interrupted", err=True)
            sys.exit(130)
        except Terminated as exc:
            click.echo(f"quatanim: terminated by {exc.signal_name}", err=True)
            sys.exit(exc.code)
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
    """Resample quaternion keyframe animation (JSON or USD) with exact SLERP and SQUAD.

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
        click.option("--method", type=click.Choice(METHODS), default=METHODS[0], show_default=True,
                     help="Rotation interpolation."),
        click.option("--extrapolate", type=click.Choice(EXTRAPOLATIONS), default=EXTRAPOLATIONS[0],
                     show_default=True, help="Outside a track's keys: hold the ends, loop, or refuse."),
        click.option("--translation", type=click.Choice(TRANSLATION_MODES), default=TRANSLATION_MODES[0],
                     show_default=True, help="Translation and scale interpolation."),
    )


def selection_options(command: F) -> F:
    """Which tracks and clips: --track, --animation."""
    return _apply(
        command,
        click.option("--track", "tracks", multiple=True, metavar="PATTERN",
                     help="Only this track (an exact name) or tracks matching this glob; repeatable."),
        click.option("--animation", "animations", multiple=True, metavar="NAME|INDEX",
                     help="Files with several clips (glTF): the clip to read, by name or index; repeatable."),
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
    )


def batch_options(command: F) -> F:
    """Batch runs: --jobs, --quiet."""
    return _apply(
        command,
        click.option("-j", "--jobs", type=click.IntRange(min=1), default=1, show_default=True,
                     help="Batch: inputs resampled in parallel processes."),
        click.option("-q", "--quiet", is_flag=True, help="Batch: no progress bar."),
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
        animations=tuple(options["animations"]),
    )


def _check_targets(targets: list[str], output_format: str | None, writer_options: dict[str, Any]) -> None:
    """Refuse, before any work, outputs that cannot take the options given (exit 2)."""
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
             **options: Any) -> None:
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
    from . import pipeline

    if output_path is not None:
        _check_targets([output_path], settings.output_format, settings.writer_options)
        pipeline.resample_file(input_paths[0], output_path, settings)
        return
    if output_dir is not None:
        pairs = pipeline.batch_outputs(input_paths, output_dir, settings.output_format)
        _check_targets([target for _, target in pairs], settings.output_format, settings.writer_options)
        _run_batch(pairs, settings, jobs, quiet)


def _run_batch(pairs: list[tuple[str, str]], settings: Any, jobs: int, quiet: bool) -> None:
    from . import pipeline

    show = not quiet and sys.stderr.isatty() and len(pairs) > 1
    failures = []
    with click.progressbar(length=len(pairs), label="resampling", file=sys.stderr,
                           hidden=not show) as bar:
        def done(source: str, message: str | None) -> None:
            if message is not None:
                failures.append(message)
                line = f"quatanim: error: {_as_flags(message, _GRID_PARAMETERS)}"
                click.echo(("\n" if show else "") + line, err=True)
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
@click.option("--method", "methods", multiple=True, type=click.Choice(METHODS),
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


@main.command()
@reports_errors
def schema() -> None:
    """Print the JSON Schema of the quatanim keyframe format."""
    from .io import jsonio

    click.echo(jsonio.schema(), nl=False)


if __name__ == "__main__":  # pragma: no cover
    main(prog_name="quatanim")
