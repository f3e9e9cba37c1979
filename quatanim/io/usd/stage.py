"""Opening a stage, and the time-metadata guard that keeps USD's time queries from hanging.

With ``timeCodesPerSecond`` (or ``framesPerSecond``) 0, negative or NaN in a
layer, USD cannot map that layer's times onto the stage's, and its time-sample
queries hang. Layers can enter a stage in ways only composition knows:
sublayers, references and payloads, variants, paths built from expression
variables (``@`"${SUB}.usda"`@``). So the guard runs after composition, on
every layer the composed stage uses (``stage.GetUsedLayers()``), and before
any time-sample query. Value clips open their layers lazily, at the first
query; :func:`check_clip_layers` checks a prim's clip layers before its
attributes are read.

Before composition, :func:`check_dependencies` follows every layer's asset
dependencies (expression variables evaluated) and refuses one that is not a
regular file: USD would block forever reading a FIFO, or read a device without end.
"""

from __future__ import annotations

import math
import os
import stat

from ...errors import InvalidDataError, Location
from .diagnostics import usd_diagnostics, usd_failure
from .records import StageSource

__all__ = ["check_clip_layers", "check_layer_timing", "open_stage", "reopen_stage", "stage_source"]


def unique_path(stem: str, used: set[str]) -> str:
    """`stem`, or `stem` with the first free suffix ``_2``, ``_3`` ... not in `used`; added to `used`.

    Distinct names can map to one prim path once made valid identifiers
    (``a b`` and ``a_b``); each still needs its own prim.
    """
    unique, n = stem, 1
    while unique in used:
        n += 1
        unique = f"{stem}_{n}"
    used.add(unique)
    return unique


def check_layer_timing(layer, display: str, root_identifier: str) -> None:
    """Refuse a layer whose authored ``timeCodesPerSecond`` or ``framesPerSecond`` is not finite and > 0."""
    where = "" if layer.identifier == root_identifier else f"layer @{os.path.basename(layer.identifier)}@: "
    for key, has, value in (
        ("timeCodesPerSecond", layer.HasTimeCodesPerSecond(), layer.timeCodesPerSecond),
        ("framesPerSecond", layer.HasFramesPerSecond(), layer.framesPerSecond),
    ):
        if has and not (math.isfinite(value) and value > 0):
            raise InvalidDataError(
                f"{where}{key} is {value:g}; it must be finite and > 0 "
                "(USD cannot map time codes to seconds otherwise)",
                Location(path=display),
            )


def check_clip_layers(prim, display: str) -> None:
    """Check the time metadata of the layers a prim's value clips will open."""
    from pxr import Sdf, Usd

    clips = Usd.ClipsAPI(prim).GetClips()
    for clip_set in clips.values():
        for asset in clip_set.get("assetPaths", []):
            resolved = asset.resolvedPath or asset.path
            try:
                layer = Sdf.Layer.FindOrOpen(resolved) if resolved else None
            except Exception:  # a clip USD cannot open gives no values, and cannot hang
                layer = None
            if layer is not None:
                check_layer_timing(layer, display, "")


def _resolved_paths(layer, variables: dict) -> list[str]:
    """Absolute paths of the files `layer` names as sublayers, references, payloads (in every variant)."""
    from pxr import Sdf

    paths = []
    for dependency in layer.GetCompositionAssetDependencies():
        asset = str(dependency)
        if Sdf.VariableExpression.IsExpression(asset):
            result = Sdf.VariableExpression(asset).Evaluate(variables)
            if result.errors or not isinstance(result.value, str):
                continue  # composition reports it
            asset = result.value
        if asset:
            paths.append(layer.ComputeAbsolutePath(asset))
    return paths


def _special_file(path: str) -> str | None:
    """'a FIFO', 'a device'... if `path` (outside a package's brackets) is not a regular file, else None."""
    outer = path.split("[", 1)[0]  # package-relative paths: the package itself is the file
    try:
        mode = os.stat(outer).st_mode
    except (OSError, ValueError):
        return None  # missing or unresolved: composition reports it
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a directory" if stat.S_ISDIR(mode) else "not a regular file"


def check_dependencies(root, display: str) -> list:
    """Refuse a layer dependency that is not a regular file, before USD opens it; return the layers opened.

    The returned layers must be kept alive until the stage is open, so that USD reuses them.
    """
    from pxr import Sdf

    variables = dict(root.expressionVariables)
    opened, seen, pending = [root], {root.identifier}, [root]
    while pending:
        layer = pending.pop()
        for path in _resolved_paths(layer, {**dict(layer.expressionVariables), **variables}):
            if path in seen:
                continue
            seen.add(path)
            kind = _special_file(path)
            if kind is not None:
                raise InvalidDataError(
                    f"layer @{os.path.basename(layer.identifier)}@ names @{path}@, which is {kind}, "
                    "not a USD file", Location(path=display))
            try:
                child = Sdf.Layer.FindOrOpen(path)
            except Exception:  # composition reports what cannot be opened
                child = None
            if child is not None:
                opened.append(child)
                pending.append(child)
    return opened


def open_stage(path: str):
    """The composed stage of `path`, every used layer's time metadata checked.

    Raises
    ------
    InvalidDataError
        Not a USD file, a composition error, or bad time metadata in any used layer.
    """
    from pxr import Sdf, Tf, Usd

    kind = _special_file(path)
    if kind is not None:
        raise InvalidDataError(f"is {kind}, not a USD file", Location(path=path))
    with usd_diagnostics():
        try:
            root = Sdf.Layer.FindOrOpen(path)
        except Tf.ErrorException as exc:
            raise usd_failure(path, exc, "not a readable USD file") from None
        if root is None:
            raise InvalidDataError("not a readable USD file", Location(path=path))
        layers = check_dependencies(root, path)
        try:
            stage = Usd.Stage.Open(root, Usd.Stage.LoadAll)
        except Tf.ErrorException as exc:
            raise usd_failure(path, exc, "cannot open the stage") from None
    del layers  # the stage holds the ones it uses
    errors = stage.GetCompositionErrors()
    if errors:
        raise InvalidDataError(f"composition error: {' '.join(str(errors[0]).split())}", Location(path=path))
    for layer in stage.GetUsedLayers():
        check_layer_timing(layer, path, root.identifier)
    return stage


def stage_source(stage, path: str) -> StageSource:
    """The picklable record of `stage`, opened from `path`."""
    root = stage.GetRootLayer()
    info = os.stat(path)
    return StageSource(
        path=os.path.abspath(path),
        identifier=root.identifier,
        mtime_ns=info.st_mtime_ns,
        size=info.st_size,
        time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
        frames_per_second=float(stage.GetFramesPerSecond()) if root.HasFramesPerSecond() else None,
        start_time_code=float(stage.GetStartTimeCode()) if root.HasStartTimeCode() else None,
        end_time_code=float(stage.GetEndTimeCode()) if root.HasEndTimeCode() else None,
    )


def reopen_stage(source: StageSource):
    """Open the stage an animation was read from again, for the writer.

    Raises
    ------
    InvalidDataError
        If the file is gone or changed since it was read.
    """
    try:
        info = os.stat(source.path)
    except OSError:
        raise InvalidDataError("the USD input is no longer there to copy from", Location(path=source.path)) from None
    if (info.st_mtime_ns, info.st_size) != (source.mtime_ns, source.size):
        raise InvalidDataError("the USD input changed since it was read; read it again", Location(path=source.path))
    return open_stage(source.path)
