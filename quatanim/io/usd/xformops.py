"""xformOps: which ones quatanim resamples, their values as quaternions and vectors, and back.

Ops are grouped by their suffix: the unsuffixed ops of a prim form the track
named by the prim path (``/World/arm``); ops with a suffix form the track
``/World/arm:pivot``. A group's keys are the union of its ops' sample times,
each op evaluated there by USD's own value resolution.

Euler ops have the meaning USD gives them: the value is always the per-axis
angles ``(x, y, z)`` in degrees, and the op's name gives the order in which
those turns apply about fixed axes: ``rotateZYX (x, y, z)`` turns about z by
``z`` first, then y, then x, which is extrinsic ``"zyx"`` with the angles
``(z, y, x)`` in :mod:`quatanim.euler`.
"""

from __future__ import annotations

import warnings

import numpy as np

from ... import euler, quat
from ...errors import InvalidDataError, Location, QuatanimError
from ...model import Track
from .diagnostics import QuatanimWarning
from .angles import KEY as ANGLES_KEY
from .angles import AuthoredAngles, authored_angles
from .records import OpSource, XformSource
from .vt import VECTOR3_TYPES, to_numpy, xyzw

__all__ = ["matrix_values", "op_values", "xform_tracks"]

_EULER_OPS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
_AXIS_OPS = ("X", "Y", "Z")
_RIGID_TOLERANCE = 1e-5
NAME_KEY = "quatanim:trackName"
#: The deepest animated prim quatanim reads (real rigs nest tens of levels).
MAX_DEPTH = 1000

#: The value types USD's xformOp schema allows, per kind of op.
_ALLOWED_TYPES = {
    "orient": frozenset({"quatf", "quatd", "quath"}),
    "euler": frozenset({"float3", "double3", "half3"}),
    "axis": frozenset({"float", "double", "half"}),
    "translate": VECTOR3_TYPES,
    "scale": VECTOR3_TYPES,
    "transform": frozenset({"matrix4d"}),
}
_CHANNEL = {"orient": "rotation", "euler": "rotation", "axis": "rotation", "translate": "translation",
            "scale": "scale", "transform": "transform"}


def _op_source(op, UsdGeom) -> OpSource | None:
    """The record of an op quatanim resamples, or None for ops it leaves alone."""
    op_type = op.GetOpType()
    name, type_name = op.GetName(), str(op.GetTypeName())
    simple = {UsdGeom.XformOp.TypeOrient: "orient", UsdGeom.XformOp.TypeTranslate: "translate",
              UsdGeom.XformOp.TypeScale: "scale", UsdGeom.XformOp.TypeTransform: "transform"}
    if op_type in simple:
        return OpSource(name, type_name, simple[op_type])
    for seq in _EULER_OPS:
        if op_type == getattr(UsdGeom.XformOp, f"TypeRotate{seq}"):
            return OpSource(name, type_name, "euler", sequence=seq.lower())
    for axis in _AXIS_OPS:
        if op_type == getattr(UsdGeom.XformOp, f"TypeRotate{axis}"):
            return OpSource(name, type_name, "axis", axis="XYZ".index(axis))
    return None


def _check_type(source: OpSource, prim: str, display: str) -> None:
    allowed = _ALLOWED_TYPES[source.kind]
    if source.type_name not in allowed:
        raise InvalidDataError(
            f"{prim}.{source.attr} has values of type {source.type_name}; "
            f"an op of this kind holds {', '.join(sorted(allowed))}",
            Location(path=display),
        )


def attribute_values(attr, times: list[float], display: str) -> list:
    """USD's resolved values of `attr` at `times`; a value block (None) is refused, naming the attribute.

    quatanim has no notion of "no value here", so it does not resample across a
    blocked interval: it refuses the file rather than invent values there.
    """
    from pxr import Usd

    query = Usd.AttributeQuery(attr)
    values = [query.Get(t) for t in times]
    for t, value in zip(times, values, strict=True):
        if value is None:
            raise InvalidDataError(
                f"{attr.GetPath()} is blocked (no value) at time {t:g}; quatanim cannot resample a blocked "
                "interval: remove the value block or author a value there",
                Location(path=display),
            )
    return values


def rotations_of(source: OpSource, values: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4), w first, of a rotation op's float64 values (N, 4) or (N, 3) or (N,): its reader."""
    if source.kind == "orient":
        return values[:, [3, 0, 1, 2]]
    if source.kind == "euler":  # USD stores (x, y, z) angles whatever the order
        return euler.from_euler(values[:, _seq_axes(source.sequence)], source.sequence, degrees=True)
    axes = np.zeros((len(values), 3))
    axes[:, source.axis] = 1.0
    return quat.from_axis_angle(axes, np.radians(values))


def _seq_axes(seq: str) -> list[int]:
    """Indices into USD's (x, y, z) angle vector, in the order the op applies them."""
    return ["xyz".index(axis) for axis in seq]


def _rigid_parts(matrices: np.ndarray, attr: str, display: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Rotation (w, x, y, z) and translation of row-vector USD matrices (T, 4, 4), or None if not rigid."""
    linear = np.transpose(matrices[:, :3, :3], (0, 2, 1))  # USD: v' = v M; ours: v' = R v
    gram = linear @ np.transpose(linear, (0, 2, 1))
    rigid = (
        np.abs(gram - np.eye(3)).max() <= _RIGID_TOLERANCE
        and np.all(np.linalg.det(linear) > 0)
        and np.abs(matrices[:, :3, 3]).max() <= _RIGID_TOLERANCE
        and np.abs(matrices[:, 3, 3] - 1).max() <= _RIGID_TOLERANCE
    )
    if not rigid:
        warnings.warn(f"{display}: {attr} has scale, shear or projection; it is left as it is, not resampled",
                      QuatanimWarning, stacklevel=2)
        return None
    return quat.from_matrix(linear), matrices[:, 3, :3].copy()


def _groups(prim, display: str, UsdGeom) -> dict[str, dict[str, tuple]]:
    """suffix -> channel -> (op, OpSource) for the prim's animated ops that quatanim resamples."""
    groups: dict[str, dict[str, tuple]] = {}
    for op in UsdGeom.Xformable(prim).GetOrderedXformOps():
        if op.IsInverseOp() or op.GetNumTimeSamples() == 0:
            continue
        source = _op_source(op, UsdGeom)
        if source is None:
            continue
        prim_path = str(prim.GetPath())
        _check_type(source, prim_path, display)
        channel = _CHANNEL[source.kind]
        suffix = source.attr.split(":", 2)[2] if source.attr.count(":") >= 2 else ""
        group = groups.setdefault(suffix, {})
        if (channel == "transform") != ("transform" in group) and group:
            raise InvalidDataError(
                f"prim {prim_path} animates a matrix op together with other ops of the same suffix; "
                "quatanim cannot resample them as one transform",
                Location(path=display),
            )
        if channel in group:
            raise InvalidDataError(
                f"prim {prim_path} has several animated {channel} ops without distinct suffixes "
                f"({group[channel][1].attr}, {source.attr})",
                Location(path=display),
            )
        group[channel] = (op, source)
    return groups


def check_depth(prim, display: str) -> None:
    """Refuse an animated prim nested absurdly deep: its path (the track's name) would cost O(depth) memory
    per track, O(depth²) for a chain of them, from a file of O(depth) bytes."""
    depth = prim.GetPath().pathElementCount
    if depth > MAX_DEPTH:
        raise InvalidDataError(
            f"an animated prim is nested {depth} levels deep; quatanim reads at most {MAX_DEPTH} levels",
            Location(path=display),
        )


def xform_tracks(prim, display: str, UsdGeom) -> list[Track]:
    """The tracks of one Xformable prim: one per op suffix with animated ops."""
    groups = _groups(prim, display, UsdGeom)
    if not groups:
        return []  # nothing else is asked of a static prim: its path string costs O(depth)
    check_depth(prim, display)
    tracks = []
    custom_name = prim.GetCustomData().get(NAME_KEY)  # GetCustomDataByKey would split the key at ":"
    prim_path = str(prim.GetPath())
    for suffix, group in groups.items():
        name = prim_path + (f":{suffix}" if suffix else "")
        if isinstance(custom_name, str) and custom_name and not suffix:
            name = custom_name
        times = sorted({t for op, _ in group.values() for t in op.GetAttr().GetTimeSamples()})
        channels: dict[str, np.ndarray | None] = {"rotations": None, "translations": None, "scales": None}
        records: dict[str, OpSource] = {}
        extra: dict[str, AuthoredAngles] = {}
        for channel, (op, source) in group.items():
            values = attribute_values(op.GetAttr(), times, display)
            if channel == "transform":
                parts = _rigid_parts(to_numpy(values, source.type_name), f"{prim_path}.{source.attr}", display)
                if parts is None:
                    break
                channels["rotations"], channels["translations"] = parts
            elif channel == "rotation":
                numbers = to_numpy(values, source.type_name)
                channels["rotations"] = rotations_of(source, numbers)
                if source.kind != "orient":  # USD's curve is linear in these angles, not a slerp of the keys
                    extra[ANGLES_KEY] = authored_angles(source, times, numbers)
            else:
                channels[f"{channel}s"] = to_numpy(values, source.type_name)
            records[channel] = source
        else:
            tracks.append(_track(name, times, channels, {"usd": XformSource(prim_path, **records), **extra}, display))
    return tracks


def _track(name: str, times: list[float], channels: dict, source: dict, display: str) -> Track:
    try:
        return Track(name, np.asarray(times, dtype=np.float64), source=source, **channels)
    except QuatanimError as exc:
        raise exc.at(path=display) from None


# --- writing ---------------------------------------------------------------------------------


def op_values(track: Track, source: OpSource) -> np.ndarray | None:
    """The values to author on the op `source` for `track`'s samples, or None if the track lacks them."""
    if source.kind == "transform":
        return matrix_values(track)
    if source.kind in ("translate", "scale"):
        return track.translations if source.kind == "translate" else track.scales
    rotations = track.rotations
    if rotations is None:
        return None
    if source.kind == "orient":
        return xyzw(rotations)
    angles = track.source.get(ANGLES_KEY)
    if isinstance(angles, AuthoredAngles) and angles.op == source and angles.describes(track):
        return angles.values  # the curve's own angles: turns past 180 degrees survive
    if source.kind == "euler":
        seq = source.sequence
        in_order = euler.unwrap(euler.to_euler(rotations, seq, degrees=True, warn=False), seq, degrees=True)
        per_axis = np.empty_like(in_order)
        per_axis[:, _seq_axes(seq)] = in_order
        return per_axis
    return np.degrees(np.unwrap(2.0 * np.arctan2(rotations[:, 1 + source.axis], rotations[:, 0])))


def matrix_values(track: Track) -> np.ndarray:
    """Row-vector USD matrices (N, 4, 4) of the track's rotations and translations."""
    matrices = np.zeros((len(track), 4, 4))
    rotation = quat.to_matrix(track.rotations) if track.rotations is not None else np.eye(3)
    matrices[:, :3, :3] = np.swapaxes(rotation, -1, -2)  # USD matrices act on row vectors
    matrices[:, 3, :3] = track.translations if track.translations is not None else 0.0
    matrices[:, 3, 3] = 1.0
    return matrices
