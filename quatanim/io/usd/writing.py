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

import logging
import os
import tempfile
import time
import warnings

import numpy as np

from ...errors import InvalidDataError, Location, OutputError, UnsupportedFormatError
from ...model import Animation, Hierarchy, Track
from ..atomic import final_path
from . import crate
from .diagnostics import QuatanimWarning, report_usd_warnings, tf_message, usd_diagnostics
from .records import OpSource, SkelSource, StageSource, XformSource
from .skel import NEW_SKELETON_TYPES, author_skel_animation, author_skeleton, on_shared_times
from .stage import reopen_stage, unique_path
from .vt import Origin, author_samples, deferred_samples, deferring_samples, numpy_dtype, to_numpy, xyzw
from .xformops import NAME_KEY, op_values, rotations_of

__all__ = ["dumps", "final_path", "stored", "write"]

_log = logging.getLogger(__name__)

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


def _author_xform(layer, track: Track, record: XformSource, display: str) -> None:
    for channel, op in (("transform", record.transform), ("rotations", record.rotation),
                        ("translations", record.translation), ("scales", record.scale)):
        if op is None:
            continue
        values = op_values(track, op)
        if values is not None:
            path = _spec_for(layer, record.prim, op.attr, op.type_name)
            author_samples(layer, path, track.times, op.type_name, values, Origin(display, channel, track.name))


def _author_tracks(layer, animation: Animation, stage, source: str, display: str) -> None:
    """`source`: the input, named by errors about its own values; `display`: the output."""
    from pxr import Sdf

    skel_groups: dict[str, list[Track]] = {}
    with Sdf.ChangeBlock():
        for track in animation.tracks:
            record = track.source.get("usd")
            if isinstance(record, SkelSource):
                skel_groups.setdefault(record.prim, []).append(track)
            elif isinstance(record, XformSource):
                _author_xform(layer, track, record, display)
        for group in skel_groups.values():
            author_skel_animation(layer, group, stage, _spec_for, source, display)


def _check_not_composed_from(stage, source: StageSource, output: str) -> None:
    """Refuse an output that is one of the layers the input stage is composed from.

    The CLI's check that the output is not the input sees only the file given; a sublayer, reference or
    payload of it is found here, once the stage is open. Writing over one would destroy the data being
    copied, and an override layer that sublayers the input would make the layer stack a cycle.
    """
    target = os.path.realpath(output)
    for layer in stage.GetUsedLayers():
        if layer.realPath and os.path.realpath(layer.realPath) == target:
            raise OutputError(f"the output is a layer that the input {os.path.basename(source.path)} is composed "
                              "from; write somewhere else", Location(path=output))


def _derived_layer(animation: Animation, source: StageSource, path: str, override: bool, display: str):
    from pxr import Sdf

    stage = reopen_stage(source)
    _check_not_composed_from(stage, source, display)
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
    _author_tracks(layer, animation, stage, source.path, display)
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
        paths.append(unique_path("/Root/" + "/".join(parts), used))
    return paths


def _author_prim(layer, track: Track, prim_path: str, Sdf, display: str) -> None:
    spec = Sdf.CreatePrimInLayer(layer, prim_path)
    parent = spec
    while parent and parent.path != Sdf.Path.absoluteRootPath:
        parent.specifier = Sdf.SpecifierDef
        if not parent.typeName:
            parent.typeName = "Xform"
        parent = parent.nameParent
    spec.SetInfo("customData", {NAME_KEY: track.name})
    order = []
    for name, type_name, channel, data in (
        ("xformOp:translate", "double3", "translations", track.translations),
        ("xformOp:orient", "quatd", "rotations", None if track.rotations is None else xyzw(track.rotations)),
        ("xformOp:scale", "double3", "scales", track.scales),
    ):
        if data is None:
            continue
        attr = Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.Find(type_name))
        author_samples(layer, attr.path, track.times, type_name, data, Origin(display, channel, track.name))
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
        if isinstance(hierarchy, Hierarchy) and hierarchy.joints:  # no joints (a morph-only glTF): no skeleton
            author_skeleton(layer, animation, hierarchy, Sdf, display)
            in_skeleton = {joint.track for joint in hierarchy.joints}
            tracks = [t for t in tracks if t.name not in in_skeleton]
        for track, prim_path in zip(tracks, _prim_paths([t.name for t in tracks]), strict=True):
            _author_prim(layer, track, prim_path, Sdf, display)
    return layer


def _uniform_rate(animation: Animation) -> float | None:
    """The samples' rate per time code if every track shares one uniform grid of >= 2 samples, else None."""
    if not animation.tracks:
        return None
    times = animation.tracks[0].times
    if len(times) < 2 or any(not np.array_equal(t.times, times) for t in animation.tracks[1:]):
        return None
    steps = np.diff(times)
    # The last step may be shorter: the end pose kept off the grid (keep_end).
    body = steps[:-1] if len(steps) > 1 else steps
    step = float(np.median(body))
    slack = 1e-9 * max(1.0, float(np.abs(times).max()))
    if not (step > 0) or np.abs(body - step).max() > slack or not 0 < steps[-1] <= step + slack:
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
        scaled = (track.times - track.times[0]) * rate
        whole = np.round(scaled)
        times = first + np.where(np.abs(scaled - whole) <= 1e-6, whole, scaled)  # an end pose stays where it is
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
    number = isinstance(frames_per_second, (int, float, np.integer, np.floating))
    if isinstance(frames_per_second, bool) or not number or not (np.isfinite(frames_per_second)
                                                                  and frames_per_second > 0):
        raise InvalidDataError(f"Expected `frames_per_second` to be a finite number > 0, got {frames_per_second!r}.")


def _check_finite(animation: Animation, display: str) -> None:
    """No NaN or infinity reaches a file (the model refuses them in input; a sampler could still make one)."""
    for track in animation.tracks:
        for field in ("times", "rotations", "translations", "scales"):
            values = getattr(track, field)
            if values is not None and not np.isfinite(values).all():
                key = int(np.flatnonzero(~np.isfinite(values).reshape(len(values), -1).all(axis=1))[0])
                raise InvalidDataError(f"`{field}` is not finite; nothing was written",
                                       Location(path=display, track=track.name, key=key))


def _layer_for(animation: Animation, path: str, override: bool, frames_per_second: float | None, display: str):
    _check_fps(frames_per_second)
    _check_finite(animation, display)
    source = animation.source.get("usd") if animation.source.get("format") == "usd" else None
    if isinstance(source, StageSource):
        layer = _derived_layer(animation, source, path, override, display)
    else:
        if override:
            raise OutputError("override needs a USD input to layer over", Location(path=display))
        animation, frames_per_second = _in_time_codes(animation, frames_per_second)
        layer = _new_layer(animation, os.path.splitext(path)[1] or ".usda", display)
        layer.timeCodesPerSecond = animation.time_codes_per_second
    _set_time_metadata(layer, animation, frames_per_second)
    return layer


#: Suffixes whose files USD writes as crate (usdc) files: .usd is usdc unless USD is told otherwise (the patcher
#: checks the file's first bytes), and a .usdz packages a .usdc.
_CRATE_SUFFIXES = (".usdc", ".usd", ".usdz")


def _export(layer, path: str, display: str) -> None:
    """Export `layer` to `path`; samples deferred by :func:`.vt.deferring_samples` go into the file after.

    The crate patcher writes them (see :mod:`.crate`); where it cannot, or
    where the file it wrote does not read back as it should, they are
    authored through Sdf and the layer exported again, as before.
    """
    _export_layer(layer, path, display)
    deferred = deferred_samples()
    if not deferred:
        return
    try:
        crate.patch(path, deferred)
    except crate.CrateUnsupported as reason:
        _log.debug("crate patch declined for %s: %s; authoring through Sdf", display, reason)
        _export_through_sdf(layer, deferred, path, display)
        return
    except OSError as exc:
        raise OutputError(f"cannot write: {exc.strerror or exc}", Location(path=display)) from None
    wrong = _check_patched(path, deferred)
    if wrong is None:
        _log.debug("crate patch wrote %d attributes' samples into %s", len(deferred), display)
        return
    # A patcher bug: the user still gets a correct file, through USD's own (slower) authoring, and a warning
    # that keeps the bug visible; only a failure of that fallback too stops the job.
    warnings.warn(f"{display}: the crate patcher wrote a wrong file ({wrong}); "
                  "wrote it through USD's own authoring instead", QuatanimWarning, stacklevel=2)
    _export_through_sdf(layer, deferred, path, display)


def _export_through_sdf(layer, deferred: list, path: str, display: str) -> None:
    from pxr import Sdf

    with Sdf.ChangeBlock(), deferring_samples(enabled=False):
        for item in deferred:
            author_samples(layer, Sdf.Path(item.path), item.times, item.type_name, item.values)
    _export_layer(layer, path, display)


def _check_patched(path: str, deferred: list) -> str | None:
    """Reopen the patched file with Sdf; what is wrong with it, or None.

    Per attribute: the sample count and, bit for bit, the first, middle and
    last samples and one inside a held run (written once, shared: see
    :func:`.crate._runs`). Cheap (USD reads only the structural sections and
    the few values asked for) and meaningful: a wrong offset, type, count or
    run shows in one of them.
    """
    from pxr import Sdf

    with usd_diagnostics() as said:
        layer = Sdf.Layer.OpenAsAnonymous(path)
        wrong = "USD cannot read it back" if layer is None else None
        for item in deferred:
            wrong = wrong or _mismatch(layer, item)
    # USD's diagnostics arrive when the block ends: what it said while reading counts as wrong too.
    if said:
        return f"{wrong or 'USD cannot read it back'}: {said[-1]}"
    return wrong


def _held(values: np.ndarray) -> list[int]:
    """The index of the first sample that repeats the one before it (bytes compared), if any."""
    rows = np.ascontiguousarray(values).reshape(len(values), -1).view(np.uint8)
    repeats = np.flatnonzero((rows[1:] == rows[:-1]).all(axis=1)) if len(rows) > 1 else np.zeros(0, dtype=int)
    return [int(repeats[0]) + 1] if len(repeats) else []


def _mismatch(layer, item) -> str | None:
    """What is wrong with one patched attribute in `layer`, or None."""
    if layer.GetNumTimeSamplesForPath(item.path) != len(item.times):
        return f"{item.path} holds the wrong number of time samples"
    count = len(item.times)
    for index in sorted({0, count // 2, count - 1, *_held(item.values)}):
        value = layer.QueryTimeSample(item.path, float(item.times[index]))
        read = None if value is None else np.asarray(
            value if item.type_name.endswith("[]") else to_numpy([value], item.type_name))
        if read is None or read.tobytes() != np.asarray(item.values[index], dtype=read.dtype).tobytes():
            return f"{item.path} reads back another value at time {item.times[index]}"
    return None


def _export_layer(layer, path: str, display: str) -> None:
    from pxr import Tf

    with usd_diagnostics() as said:
        try:
            ok = layer.Export(path)
        except Tf.ErrorException as exc:
            raise OutputError(f"cannot write: USD: {tf_message(exc)}", Location(path=display)) from None
    if not ok:
        reason = f": {said[-1]}" if said else ""
        raise OutputError(f"cannot write: USD could not write the file{reason}", Location(path=display))
    report_usd_warnings(said, display)


def write(animation: Animation, path: str, override: bool = False, frames_per_second: float | None = None,
          scratch: str | None = None) -> None:
    """Write a USD file at `path`, in this process: :func:`quatanim.io.usd.write` without `isolate`.

    Its suffix picks usda, usdc or usdz (see the module docs); the parameters are documented there.
    `scratch`, for ``.usdz``: an empty private folder the caller removes (a child killed while packaging
    cannot remove its own); without it, one of our own.
    """
    display = final_path(path)
    suffix = os.path.splitext(path)[1].lower()
    with deferring_samples(enabled=suffix in _CRATE_SUFFIXES):
        if suffix == ".usdz":
            if override:
                raise UnsupportedFormatError("override cannot be packaged as .usdz; write .usda or .usdc",
                                             Location(path=display))
            if scratch is None:
                with tempfile.TemporaryDirectory(prefix="quatanim-usdz-") as folder:
                    _write_usdz(animation, path, display, frames_per_second, folder)
            else:
                _write_usdz(animation, path, display, frames_per_second, scratch)
            return
        _export(_layer_for(animation, path, override, frames_per_second, display), path, display)


#: The zip time stamp of every file in a .usdz: USD takes it from the file's mtime, in local time, so a fixed
#: local time gives the same bytes on every machine and in every run.
_USDZ_TIME = (2000, 1, 1, 0, 0, 0, 0, 0, -1)


def _write_usdz(animation: Animation, path: str, display: str, frames_per_second: float | None,
                folder: str) -> None:
    """The layer as usdc in the private `folder`, named after the output (``arm.usdz`` holds ``arm.usdc``),
    packaged there and copied to `path`.

    The package holds its own copies of the textures and files the layer references, also those inside
    a ``.usdz`` input (see :mod:`.package`), never the input package itself; a referenced FIFO or device
    is refused first. Byte-deterministic: the same content, names and time stamps in every run. USD
    writes the package through a temporary file of its own beside the package: in `folder`, so that
    nothing of it is left beside the output when the writer is killed.
    """
    import shutil

    from pxr import Sdf, UsdUtils

    from .package import localize_assets

    stem = os.path.splitext(os.path.basename(display))[0] or "animation"
    layers = os.path.join(folder, "layer")
    os.mkdir(layers)
    inner = os.path.join(layers, f"{stem}.usdc")
    _export(_layer_for(animation, inner, False, frames_per_second, display), inner, display)
    stamp = time.mktime(_USDZ_TIME)
    localize_assets(inner, stamp, display)
    package = os.path.join(folder, f"{stem}.usdz")
    with usd_diagnostics() as said:
        ok = UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(inner), package)
    if not ok:
        reason = f": {said[-1].replace(package, display)}" if said else ""  # not our private folder's name
        raise OutputError(f"USD could not package the file{reason}", Location(path=display))
    try:
        shutil.copyfile(package, path)
    except OSError as exc:
        raise OutputError(f"cannot write: {exc.strerror or exc}", Location(path=display)) from None


def dumps(animation: Animation, override: bool = False, frames_per_second: float | None = None) -> bytes:
    """The stage as usda text (for ``-o -`` with ``--format usda``)."""
    return _layer_for(animation, "-.usda", override, frames_per_second, "-").ExportToString().encode("utf-8")


# --- what the file holds ----------------------------------------------------------------------------

#: The value types of the prims a new stage gets, per channel (see :func:`_author_prim`).
_NEW_PRIM_TYPES = {"rotations": "quatd", "translations": "double3", "scales": "double3"}


def _rounded(values: np.ndarray, type_name: str) -> np.ndarray:
    return np.asarray(values, dtype=numpy_dtype(type_name)).astype(np.float64)


def _stored_track(track: Track, types: dict[str, str], raw: dict[str, np.ndarray], rotation_op: OpSource | None,
                  times: np.ndarray | None = None) -> Track:
    """A track of what the file holds, read back in float64, with its records for :func:`.resolution.resolve`.

    `raw` holds each channel's values as the file stores them (quaternions x, y, z, w, or
    a rotation op's angles); `rotation_op` reads rotations from them (None: a quaternion).
    """
    storage = {"format": "USD", "times": "double time codes", **{c: t.removesuffix("[]") for c, t in types.items()}}
    resolves = {c: numpy_dtype(t).name for c, t in types.items()}
    rotations = raw.get("rotations")
    if rotations is not None:
        rotations = rotations[:, [3, 0, 1, 2]] if rotation_op is None else rotations_of(rotation_op, rotations)
    return Track(track.name, track.times if times is None else times, rotations, raw.get("translations"),
                 source={"storage": storage, "resolves": resolves, "usd_values": raw, "rotation_op": rotation_op},
                 scales=raw.get("scales"))


def _stored_xform(track: Track, record: XformSource) -> Track:
    if record.transform is not None:  # matrix4d: double precision, as the track's own values
        return track
    types, raw = {}, {}
    for channel, op in (("rotations", record.rotation), ("translations", record.translation),
                        ("scales", record.scale)):
        data = None if op is None else op_values(track, op)
        if op is not None and data is not None:
            types[channel] = op.type_name
            raw[channel] = _rounded(data, op.type_name)
    orient = record.rotation is None or record.rotation.kind == "orient"
    return _stored_track(track, types, raw, None if orient else record.rotation)


def _stored_joints(tracks: list[Track], types: dict[str, str]) -> list[Track]:
    """Joints of one SkelAnimation: on the union of their key times (as the writer puts them), rounded."""
    out = []
    for track in on_shared_times(tracks):
        present = {c: t for c, t in types.items() if getattr(track, c) is not None}
        raw = {c: _rounded(xyzw(getattr(track, c)) if c == "rotations" else getattr(track, c), t)
               for c, t in present.items()}
        out.append(_stored_track(track, present, raw, None))
    return out


def _stored_tracks(animation: Animation, derived: bool) -> list[Track]:
    by_name: dict[str, Track] = {}
    groups: dict[str, list[Track]] = {}
    group_types: dict[str, dict[str, str]] = {}
    hierarchy = animation.source.get("hierarchy")
    joints = {j.track for j in hierarchy.joints} if not derived and isinstance(hierarchy, Hierarchy) else set()
    for track in animation.tracks:
        record = track.source.get("usd") if derived else None
        if isinstance(record, SkelSource):
            groups.setdefault(record.prim, []).append(track)
            group_types[record.prim] = dict(record.types)
        elif isinstance(record, XformSource):
            by_name[track.name] = _stored_xform(track, record)
        elif track.name in joints:
            groups.setdefault("", []).append(track)
            group_types[""] = NEW_SKELETON_TYPES
        elif derived:
            by_name[track.name] = track  # not written (no USD record): nothing to round
        else:
            present = {c: t for c, t in _NEW_PRIM_TYPES.items() if getattr(track, c) is not None}
            by_name[track.name] = _stored_track(track, present, {
                c: xyzw(getattr(track, c)) if c == "rotations" else np.asarray(getattr(track, c)) for c in present},
                None)
    for prim, group in groups.items():
        by_name.update((t.name, t) for t in _stored_joints(group, group_types[prim]))
    return [by_name[track.name] for track in animation.tracks]


def stored(animation: Animation, override: bool = False, frames_per_second: float | None = None) -> Animation:
    """`animation` as the written USD file holds it, read back in float64: what USD's own value resolution sees.

    Each attribute's values are rounded to its value type, as the writer authors them
    (a USD input's own types: ``quatf``, ``quath``, ``float3``, Euler angles in
    ``float3``...; a new stage's ``quatd`` and ``double3``, a new skeleton's
    ``quatf[]``, ``float3[]`` and ``half3[]``), rotations read back by the reader's
    own conversion and normalized; the joints of one SkelAnimation are on the union
    of their key times, as :func:`.skel.on_shared_times` writes them. Times are
    double time codes, in the time base the file gets. Each track's
    ``source["storage"]`` names the format, the times' and each channel's type;
    ``source["resolves"]`` (numpy dtypes), ``["usd_values"]`` (the stored values) and
    ``["rotation_op"]`` (an Euler or single-axis op, or None) are what
    :func:`.resolution.resolve` needs to evaluate the file as pxr does. A matrix op's
    track (``matrix4d``, double) is returned as it is.
    Tracks correspond one to one, in order, with `animation`'s.
    """
    source = animation.source.get("usd") if animation.source.get("format") == "usd" else None
    derived = isinstance(source, StageSource)
    if not derived:
        animation, _ = _in_time_codes(animation, frames_per_second)
    return Animation(_stored_tracks(animation, derived), animation.time_codes_per_second, animation.metadata)
