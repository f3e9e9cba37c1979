"""Writing: a resampled copy of the input stage, an override layer, or a new stage; .usdz packages.

From a USD input, the output is a **flattened copy** of the composed stage
(reopened from ``animation.source["usd"]``) in which the animated attributes'
time samples are replaced by the resampled ones; everything else is kept,
value types included. With ``override=True`` the output is a layer that
sublayers the input and holds only ``over`` opinions for the resampled
attributes.

From any other input, the output is a new stage with a default prim ``/Root``
and one Xform per track (``xformOp:translate`` double3, ``xformOp:orient``
quatd, ``xformOp:scale`` double3). With a :class:`~quatanim.model.Hierarchy` in
``animation.source["hierarchy"]``, ``/Root`` is a SkelRoot holding a Skeleton and
its SkelAnimation instead (see :func:`.skel.author_skeleton`).

Time metadata follows the bake: ``startTimeCode``/``endTimeCode`` are the
written samples' range, ``framesPerSecond`` is `frames_per_second` when given,
and ``timeCodesPerSecond`` is the animation's, except that an animation timed
in seconds (``time_codes_per_second == 1``, as glTF) whose samples lie on one
uniform grid is written with ``timeCodesPerSecond`` equal to the grid's rate
and its times multiplied by it, so that grid samples fall on integer time codes
(seconds are preserved).
"""

from __future__ import annotations

import os
import re
import tempfile
import time

import numpy as np

from ...errors import InvalidDataError, Location, OutputError, UnsupportedFormatError
from ...model import Animation, Hierarchy, Track
from .diagnostics import report_usd_warnings, tf_message, usd_diagnostics
from .records import SkelSource, StageSource, XformSource
from .skel import author_skel_animation, author_skeleton
from .stage import reopen_stage
from .vt import vt_array, xyzw
from .xformops import NAME_KEY, op_values

__all__ = ["dumps", "final_path", "write"]

_TEMP_NAME = re.compile(r"^\.(?P<stem>.+)\.[^.]+\.tmp(?P<suffix>\.[^.]+)$")


def final_path(path: str) -> str:
    """The path the user asked for, given the temporary path :func:`quatanim.io.save` writes first."""
    directory, base = os.path.split(path)
    match = _TEMP_NAME.match(base)
    return os.path.join(directory, match["stem"] + match["suffix"]) if match else path


def _spec_for(layer, prim_path: str, name: str, type_name: str):
    """The attribute's path in `layer`, its time samples cleared (an ``over`` is created where it is missing)."""
    from pxr import Sdf

    path = Sdf.Path(prim_path).AppendProperty(name)
    spec = layer.GetAttributeAtPath(path)
    if spec is None:
        prim_spec = layer.GetPrimAtPath(prim_path) or Sdf.CreatePrimInLayer(layer, prim_path)
        spec = Sdf.AttributeSpec(prim_spec, name, Sdf.ValueTypeNames.Find(type_name))
    spec.ClearInfo("timeSamples")
    return path


def set_samples(layer, attr_path, times: np.ndarray, values) -> None:
    """Author `values` (a Vt array, one element per time) at `times`."""
    set_sample = layer.SetTimeSample
    for t, v in zip(times.tolist(), values, strict=True):
        set_sample(attr_path, t, v)


def _author_xform(layer, track: Track, record: XformSource) -> None:
    for op in (record.transform, record.rotation, record.translation, record.scale):
        if op is None:
            continue
        values = op_values(track, op)
        if values is not None:
            path = _spec_for(layer, record.prim, op.attr, op.type_name)
            set_samples(layer, path, track.times, vt_array(op.type_name, values))


def _author_tracks(layer, animation: Animation, stage, display: str) -> None:
    from pxr import Sdf

    skel_groups: dict[str, list[Track]] = {}
    with Sdf.ChangeBlock():
        for track in animation.tracks:
            record = track.source.get("usd")
            if isinstance(record, SkelSource):
                skel_groups.setdefault(record.prim, []).append(track)
            elif isinstance(record, XformSource):
                _author_xform(layer, track, record)
        for group in skel_groups.values():
            author_skel_animation(layer, group, stage, _spec_for, display)


def _derived_layer(animation: Animation, source: StageSource, path: str, override: bool):
    from pxr import Sdf

    stage = reopen_stage(source)
    if override:
        root = stage.GetRootLayer()
        layer = Sdf.Layer.CreateAnonymous(os.path.splitext(path)[1] or ".usda")
        layer.subLayerPaths.append(os.path.relpath(source.path, os.path.dirname(os.path.abspath(path))))
        # Same time base as the input, or USD would rescale the sublayer's times.
        for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode", "upAxis", "metersPerUnit"):
            if root.pseudoRoot.HasInfo(key):
                layer.pseudoRoot.SetInfo(key, root.pseudoRoot.GetInfo(key))
        if root.HasDefaultPrim():
            layer.defaultPrim = root.defaultPrim
    else:
        with usd_diagnostics():
            layer = stage.Flatten()
        # Flatten names the input by its absolute path; the file name alone keeps outputs machine-independent.
        layer.documentation = f"Generated by quatanim from {os.path.basename(source.path)}"
    _author_tracks(layer, animation, stage, source.path)
    return layer


def _check_names(animation: Animation, display: str) -> None:
    for track in animation.tracks:
        if "\0" in track.name:
            raise UnsupportedFormatError(
                "USD strings cannot hold a NUL character (USD would cut the track name there); rename the track",
                Location(path=display, track=track.name),
            )
        try:
            track.name.encode("utf-8")
        except UnicodeEncodeError:
            raise UnsupportedFormatError("the track name is not valid Unicode (a lone surrogate); USD stores UTF-8",
                              Location(path=display, track=track.name)) from None


def _prim_paths(names: list[str]) -> list[str]:
    from pxr import Tf

    used: set[str] = set()
    paths = []
    for name in names:
        parts = [Tf.MakeValidIdentifier(part) for part in name.strip("/").split("/") if part] or ["track"]
        candidate = "/Root/" + "/".join(parts)
        unique, n = candidate, 1
        while unique in used:
            n += 1
            unique = f"{candidate}_{n}"
        used.add(unique)
        paths.append(unique)
    return paths


def _author_prim(layer, track: Track, prim_path: str, Sdf) -> None:
    spec = Sdf.CreatePrimInLayer(layer, prim_path)
    parent = spec
    while parent and parent.path != Sdf.Path.absoluteRootPath:
        parent.specifier = Sdf.SpecifierDef
        if not parent.typeName:
            parent.typeName = "Xform"
        parent = parent.nameParent
    spec.SetInfo("customData", {NAME_KEY: track.name})
    order = []
    for name, type_name, data in (
        ("xformOp:translate", "double3", track.translations),
        ("xformOp:orient", "quatd", None if track.rotations is None else xyzw(track.rotations)),
        ("xformOp:scale", "double3", track.scales),
    ):
        if data is None:
            continue
        attr = Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.Find(type_name))
        set_samples(layer, attr.path, track.times, vt_array(type_name, data))
        order.append(name)
    order_attr = Sdf.AttributeSpec(spec, "xformOpOrder", Sdf.ValueTypeNames.TokenArray,
                                   variability=Sdf.VariabilityUniform)
    order_attr.default = order


def _new_layer(animation: Animation, suffix: str, display: str):
    from pxr import Sdf, UsdGeom

    _check_names(animation, display)
    layer = Sdf.Layer.CreateAnonymous(suffix)
    hierarchy = animation.source.get("hierarchy")
    with Sdf.ChangeBlock():
        Sdf.PrimSpec(layer, "Root", Sdf.SpecifierDef, "Xform")
        layer.defaultPrim = "Root"
        layer.timeCodesPerSecond = animation.time_codes_per_second
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y)
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 1.0)
        tracks = list(animation.tracks)
        if isinstance(hierarchy, Hierarchy):
            author_skeleton(layer, animation, hierarchy, Sdf)
            in_skeleton = {joint.track for joint in hierarchy.joints}
            tracks = [t for t in tracks if t.name not in in_skeleton]
        for track, prim_path in zip(tracks, _prim_paths([t.name for t in tracks]), strict=True):
            _author_prim(layer, track, prim_path, Sdf)
    return layer


def _uniform_rate(animation: Animation) -> float | None:
    """The samples' rate per time code if every track shares one uniform grid of >= 2 samples, else None."""
    if not animation.tracks:
        return None
    times = animation.tracks[0].times
    if len(times) < 2 or any(not np.array_equal(t.times, times) for t in animation.tracks[1:]):
        return None
    steps = np.diff(times)
    step = float(np.median(steps))
    if not (step > 0) or np.abs(steps - step).max() > 1e-9 * max(1.0, float(np.abs(times).max())):
        return None
    rate = 1.0 / step
    return float(round(rate)) if abs(rate - round(rate)) <= 1e-6 * rate else rate


def _in_time_codes(animation: Animation, frames_per_second: float | None) -> tuple[Animation, float | None]:
    """A seconds-timed animation on a uniform grid, retimed so its samples fall on integer time codes."""
    if animation.time_codes_per_second != 1.0:
        return animation, frames_per_second
    rate = _uniform_rate(animation)
    if rate is None or (frames_per_second is not None and frames_per_second != rate):
        return animation, frames_per_second
    tracks = []
    for track in animation.tracks:
        # The first sample where it falls, then exactly one time code per sample: start*rate + k.
        first = float(track.times[0]) * rate
        if abs(first - round(first)) <= 1e-9 * max(1.0, abs(first)):
            first = float(round(first))
        times = first + np.round((track.times - track.times[0]) * rate)
        tracks.append(Track(track.name, times, track.rotations, track.translations, track.metadata, track.source,
                            track.scales))
    return Animation(tracks, rate, animation.metadata, animation.source), rate


def _set_time_metadata(layer, animation: Animation, frames_per_second: float | None) -> None:
    """startTimeCode/endTimeCode = the written samples' range; framesPerSecond = the baked rate when known."""
    if animation.tracks:
        layer.startTimeCode = float(min(t.times[0] for t in animation.tracks))
        layer.endTimeCode = float(max(t.times[-1] for t in animation.tracks))
    if frames_per_second is not None:
        layer.framesPerSecond = float(frames_per_second)


def _check_fps(frames_per_second: float | None) -> None:
    if frames_per_second is None:
        return
    if isinstance(frames_per_second, bool) or not isinstance(frames_per_second, (int, float, np.floating)) or \
            not (np.isfinite(frames_per_second) and frames_per_second > 0):
        raise InvalidDataError(f"Expected `frames_per_second` to be a finite number > 0, got {frames_per_second!r}.")


def _layer_for(animation: Animation, path: str, override: bool, frames_per_second: float | None, display: str):
    _check_fps(frames_per_second)
    source = animation.source.get("usd") if animation.source.get("format") == "usd" else None
    if isinstance(source, StageSource):
        layer = _derived_layer(animation, source, path, override)
    else:
        if override:
            raise OutputError("override needs a USD input to layer over", Location(path=display))
        animation, frames_per_second = _in_time_codes(animation, frames_per_second)
        layer = _new_layer(animation, os.path.splitext(path)[1] or ".usda", display)
        layer.timeCodesPerSecond = animation.time_codes_per_second
    _set_time_metadata(layer, animation, frames_per_second)
    return layer


def _export(layer, path: str, display: str) -> None:
    from pxr import Tf

    with usd_diagnostics() as said:
        try:
            ok = layer.Export(path)
        except Tf.ErrorException as exc:
            raise OutputError(f"USD could not write the file: {tf_message(exc)}", Location(path=display)) from None
    if not ok:
        reason = f": {said[-1]}" if said else ""
        raise OutputError(f"USD could not write the file{reason}", Location(path=display))
    report_usd_warnings(said, display)


def write(animation: Animation, path: str, override: bool = False, frames_per_second: float | None = None) -> None:
    """Write a USD file at `path`; its suffix picks usda, usdc or usdz (see the module docs).

    Parameters
    ----------
    animation : Animation
    path : str
        Usually the temporary path :func:`quatanim.io.save` renames afterwards.
    override : bool
        USD input only: write a layer of ``over`` opinions that sublayers the input.
    frames_per_second : float, optional
        The baked rate, authored as ``framesPerSecond``.
    """
    display = final_path(path)
    if os.path.splitext(path)[1].lower() == ".usdz":
        if override:
            raise UnsupportedFormatError("override cannot be packaged as .usdz; write .usda or .usdc",
                                         Location(path=display))
        _write_usdz(animation, path, display, frames_per_second)
        return
    _export(_layer_for(animation, path, override, frames_per_second, display), path, display)


#: The zip time stamp of every file in a .usdz: USD takes it from the file's mtime, in local time, so a fixed
#: local time gives the same bytes on every machine and in every run.
_USDZ_TIME = (2000, 1, 1, 0, 0, 0, 0, 0, -1)


def _write_usdz(animation: Animation, path: str, display: str, frames_per_second: float | None) -> None:
    """The layer as usdc in a private folder, named after the output (``arm.usdz`` holds ``arm.usdc``), packaged.

    Byte-deterministic: the same content, name and time stamp in every run.
    """
    from pxr import Sdf, UsdUtils

    stem = os.path.splitext(os.path.basename(display))[0] or "animation"
    with tempfile.TemporaryDirectory(prefix="quatanim-usdz-") as folder:
        inner = os.path.join(folder, f"{stem}.usdc")
        _export(_layer_for(animation, inner, False, frames_per_second, display), inner, display)
        stamp = time.mktime(_USDZ_TIME)
        os.utime(inner, (stamp, stamp))
        with usd_diagnostics() as said:
            ok = UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(inner), path)
        if not ok:
            reason = f": {said[-1]}" if said else ""
            raise OutputError(f"USD could not package the file{reason}", Location(path=display))


def dumps(animation: Animation, override: bool = False, frames_per_second: float | None = None) -> bytes:
    """The stage as usda text (for ``-o -`` with ``--format usda``)."""
    return _layer_for(animation, "-.usda", override, frames_per_second, "-").ExportToString().encode("utf-8")
