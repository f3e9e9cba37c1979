"""glTF animations -> quatanim Animations (one per clip), with records for the writer."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import Any, cast
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ...errors import InvalidDataError, Location, QuatanimError
from ...model import Animation, Hierarchy, Joint, Track
from ..restpose import Rest, RestPoseWarning, as_tuples, decompose
from ._accessors import read_accessor
from ._document import Document, fail, load

#: glTF channel path -> (Track attribute, components).
CHANNELS = {"rotation": ("rotations", 4), "translation": ("translations", 3), "scale": ("scales", 3)}
INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")
#: The default rate of a glTF source: gltfpack's resampling rate.
DEFAULT_FPS = 30.0
_WXYZ = [3, 0, 1, 2]


@dataclass(frozen=True)
class GltfSource:
    """Where a clip came from: kept in ``Animation.source["gltf"]`` for the writer.

    Attributes
    ----------
    path : str
        The file, absolute.
    clip_index : int
        Index in the file's ``animations``.
    clip_name : str or None
        The animation's ``name``, if it has one.
    size, mtime_ns : int
        The file's size and modification time when read (the writer refuses a changed file).
    """

    path: str
    clip_index: int
    clip_name: str | None
    size: int
    mtime_ns: int


@dataclass(frozen=True, eq=False)
class GltfChannel:
    """One glTF channel behind a track's rotation, translation or scale.

    ``times`` are the sampler's input (seconds, float32 values as float64). ``values``
    are the outputs as stored (rotations reordered to w, x, y, z but not normalized), and
    for ``CUBICSPLINE`` ``in_tangents`` and ``out_tangents`` likewise, each (N, k); the
    evaluator needs them because the spec evaluates the cubic before normalizing.
    """

    path: str
    channel: int
    sampler: int
    interpolation: str
    times: NDArray[np.float64]
    values: NDArray[np.float64]
    in_tangents: NDArray[np.float64] | None = None
    out_tangents: NDArray[np.float64] | None = None


def keyed_at(track: Track, times: NDArray[np.float64]) -> bool:
    """`track` is keyed at exactly `times` (a record made for these keys still describes it)."""
    own = np.asarray(track.times)
    return times is track.times or (times.shape == own.shape and np.array_equal(times, own))


@dataclass(frozen=True, eq=False)
class StepCurves:
    """``Track.source["gltf_step"]``: the channels (glTF paths) that hold STEP curves at `times`.

    :func:`sample_track` records it on what it resamples from STEP samplers, so that the
    writer keeps them STEP. It describes the track only while the track's times are
    `times` (a reduced or edited copy is not a STEP curve any more).
    """

    times: NDArray[np.float64]
    paths: frozenset[str]

    def describes(self, track: Track) -> bool:
        return keyed_at(track, self.times)


@dataclass(frozen=True, eq=False)
class ChannelInterpolations:
    """``Track.source["gltf_interpolation"]``: the sampler interpolation of some channels (glTF paths), whatever
    the writer's option, while the track is keyed at `times`.

    :func:`quatanim.reduction.reduce_animation` records it on a track reduced as a step curve in a file
    reduced with another method (``{'rotation': 'STEP'}``), and on a track kept as authored (every
    channel's own interpolation, so that the writer keeps the authored samplers).
    """

    times: NDArray[np.float64]
    kinds: Mapping[str, str]

    def describes(self, track: Track) -> bool:
        return keyed_at(track, self.times)


@dataclass(frozen=True, eq=False)
class GltfTrack:
    """``Track.source["gltf"]``: the node a track animates and the channels it came from."""

    node: int
    channels: tuple[GltfChannel, ...]

    def channel(self, path: str) -> GltfChannel | None:
        return next((c for c in self.channels if c.path == path), None)


# --- node names --------------------------------------------------------------------------------


def node_parents(doc: Document) -> list[int]:
    """Parent index of every node (-1 for roots); refuses cycles and shared children."""
    nodes = doc.items("nodes")
    parents = [-1] * len(nodes)
    for index, node in enumerate(nodes):
        children = node.get("children", []) if isinstance(node, dict) else []
        for child in children if isinstance(children, list) else []:
            doc.item("nodes", child, f"nodes[{index}].children")
            if parents[child] != -1 or child == index:
                raise fail(doc.path, f"nodes[{index}].children", f"node {child} has more than one parent")
            parents[child] = index
    acyclic: set[int] = set()  # nodes whose chain of parents is known to end at a root
    for start in range(len(nodes)):
        chain: set[int] = set()
        at = start
        while at != -1 and at not in acyclic:
            if at in chain:
                raise fail(doc.path, f"nodes[{start}]", "the node hierarchy has a cycle")
            chain.add(at)
            at = parents[at]
        acyclic |= chain
    return parents


#: Deeper node hierarchies are refused: every level repeats in the names below it.
MAX_DEPTH = 1000


class NodePaths:
    """Track names: ``/Root/Child`` node paths, unique (see the package docs), made on demand.

    Only the animated nodes and their ancestors are ever named, so a file with many
    nodes costs memory in proportion to what is animated.
    """

    def __init__(self, doc: Document, parents: list[int]):
        self.path, self.parents = doc.path, parents
        segments = []
        for node in doc.items("nodes"):
            name = node.get("name") if isinstance(node, dict) else None
            segments.append(name.replace("/", "_") if isinstance(name, str) else "")
        siblings: dict[tuple[int, str], int] = {}
        for index, segment in enumerate(segments):
            siblings[(parents[index], segment)] = siblings.get((parents[index], segment), 0) + 1
        self.segments = [segment if segment and siblings[(parents[index], segment)] == 1 else f"{segment}#{index}"
                         for index, segment in enumerate(segments)]
        self._paths: dict[int, str] = {}
        self._depths: dict[int, int] = {}

    def __getitem__(self, index: int) -> str:
        chain = []
        at = index
        while at != -1 and at not in self._paths:
            chain.append(at)
            at = self.parents[at]
        prefix, depth = ("", 0) if at == -1 else (self._paths[at], self._depths[at])
        if depth + len(chain) > MAX_DEPTH:
            raise fail(self.path, f"nodes[{index}]", f"the node hierarchy is more than {MAX_DEPTH} levels deep")
        for node in reversed(chain):
            prefix, depth = f"{prefix}/{self.segments[node]}", depth + 1
            self._paths[node], self._depths[node] = prefix, depth
        return self._paths[index]

    def depth(self, index: int) -> int:
        self[index]
        return self._depths[index]


# --- clips -------------------------------------------------------------------------------------


def clip_label(index: int, spec: Any) -> str:
    name = spec.get("name") if isinstance(spec, dict) else None
    return f"{index} {name!r}" if isinstance(name, str) else f"{index} (unnamed)"


def select_clips(doc: Document, selectors: Sequence[str]) -> list[int]:
    """Clip indices for `selectors` (names or decimal indices), in the order given."""
    specs = doc.items("animations")
    chosen: list[int] = []
    for selector in selectors:
        text = str(selector)
        matches = [i for i, s in enumerate(specs) if isinstance(s, dict) and s.get("name") == text]
        if not matches and text.isascii() and text.isdigit() and int(text) < len(specs):
            matches = [int(text)]
        if not matches:
            known = ", ".join(clip_label(i, s) for i, s in enumerate(specs)) or "none"
            raise InvalidDataError(f"no animation {text!r} in the file (animations: {known})",
                                   Location(path=doc.path))
        chosen.extend(m for m in matches if m not in chosen)
    return chosen


def _check_sampler_index(doc: Document, clip: int, sampler_index: Any, where: str) -> list[Any]:
    """The animation's samplers, once `sampler_index` is known to be one of them."""
    samplers = doc.tree["animations"][clip].get("samplers", [])
    count = len(samplers) if isinstance(samplers, list) else 0
    if isinstance(sampler_index, bool) or not isinstance(sampler_index, int) or not 0 <= sampler_index < count:
        raise fail(doc.path, where, f"sampler index {sampler_index!r} is out of range (the animation has {count})")
    return samplers


def _sampler_data(doc: Document, clip: int, sampler_index: Any, where: str) -> tuple[NDArray, NDArray, str]:
    samplers = _check_sampler_index(doc, clip, sampler_index, where)
    place = f"animations[{clip}].samplers[{sampler_index}]"
    sampler = samplers[sampler_index]
    if not isinstance(sampler, dict):
        raise fail(doc.path, place, "expected an object")
    interpolation = sampler.get("interpolation", "LINEAR")
    if not isinstance(interpolation, str) or interpolation not in INTERPOLATIONS:
        raise fail(doc.path, place, f"unknown interpolation {interpolation!r}")
    times, spec = read_accessor(doc, sampler.get("input"), f"{place}.input")
    if spec.get("type") != "SCALAR" or spec.get("componentType") != 5126:
        raise fail(doc.path, f"{place}.input", "expected a SCALAR float accessor of times")
    times = times[:, 0]
    if times.size == 0:
        raise fail(doc.path, f"{place}.input", "has no keys")
    if not np.isfinite(times).all():
        raise fail(doc.path, f"{place}.input", "times must be finite")
    steps = np.diff(times)
    if (steps <= 0).any():
        key = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise fail(doc.path, f"{place}.input",
                   f"times must increase, got {times[key]:.9g} after {times[key - 1]:.9g} at key {key}")
    values, _ = read_accessor(doc, sampler.get("output"), f"{place}.output")
    return times, values, interpolation


def _channel(doc: Document, clip: int, index: int, channel: dict[str, Any]) -> tuple[int, GltfChannel] | None:
    where = f"animations[{clip}].channels[{index}]"
    target = channel.get("target")
    if not isinstance(target, dict):
        raise fail(doc.path, where, "expected a target object")
    path = target.get("path")
    if not isinstance(path, str):
        raise fail(doc.path, f"{where}.target.path", f"expected a string, got {path!r}")
    # Every channel needs a valid sampler, also one quatanim passes through: the writer renumbers them all.
    sampler_index = channel.get("sampler")
    _check_sampler_index(doc, clip, sampler_index, where)
    if path not in CHANNELS or "node" not in target:
        return None  # weights, KHR_animation_pointer and the like: kept untouched by the writer
    node = target["node"]
    doc.item("nodes", node, f"{where}.target.node")
    times, values, interpolation = _sampler_data(doc, clip, sampler_index, where)
    place = f"animations[{clip}].samplers[{sampler_index}].output"
    width = CHANNELS[path][1]
    if values.shape[1] != width:
        raise fail(doc.path, place, f"expected a VEC{width} accessor for {path}, got {values.shape[1]} components")
    per_key = 3 if interpolation == "CUBICSPLINE" else 1
    if values.shape[0] != per_key * times.size:
        expected = "3 x" if per_key == 3 else "the same as"
        raise fail(doc.path, place, f"{interpolation} output has {values.shape[0]} elements, expected {expected} "
                                    f"the input's {times.size}")
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        raise fail(doc.path, place, f"element {int(np.flatnonzero(~finite)[0])} is not finite")
    if path == "rotation":
        values = values[:, _WXYZ]
    tangents: tuple[NDArray | None, NDArray | None] = (None, None)
    if per_key == 3:
        triples = values.reshape(times.size, 3, width)
        tangents = (triples[:, 0], triples[:, 2])
        values = triples[:, 1]
    record = GltfChannel(path, index, cast(int, sampler_index), interpolation, times, values, *tangents)
    return node, record


def _node_tracks(doc: Document, clip: int) -> dict[int, list[GltfChannel]]:
    spec = doc.tree["animations"][clip]
    channels = spec.get("channels", [])
    if not isinstance(channels, list):
        raise fail(doc.path, f"animations[{clip}].channels", "expected an array")
    by_node: dict[int, list[GltfChannel]] = {}
    for index, channel in enumerate(channels):
        if not isinstance(channel, dict):
            raise fail(doc.path, f"animations[{clip}].channels[{index}]", "expected an object")
        found = _channel(doc, clip, index, channel)
        if found is None:
            continue
        node, record = found
        if any(c.path == record.path for c in by_node.get(node, [])):
            raise fail(doc.path, f"animations[{clip}].channels[{index}]",
                       f"node {node} {record.path} is animated twice in one animation")
        by_node.setdefault(node, []).append(record)
    return by_node


def _tracks(doc: Document, clip: int, names: NodePaths) -> list[Track]:
    tracks = []
    for node, channels in sorted(_node_tracks(doc, clip).items()):
        shared = all(np.array_equal(c.times, channels[0].times) for c in channels)
        groups = [channels] if shared else [[c] for c in channels]
        for group in groups:
            name = names[node] if shared else f"{names[node]}:{group[0].path}"
            arrays: dict[str, Any] = {CHANNELS[c.path][0]: c.values for c in group}
            source: dict[str, Any] = {"gltf": GltfTrack(node, tuple(group))}
            if any(c.path == "rotation" and c.interpolation == "STEP" for c in group):
                # As a JSON track's "interpolation": resample's default method for it (and JSON output says so).
                source["interpolation"] = "step"
            try:
                track = Track(name, group[0].times, source=source, **arrays)
            except QuatanimError as exc:
                bad = next((c for c in group if CHANNELS[c.path][0] == exc.location.field), group[0])
                raise type(exc)(f"animations[{clip}].samplers[{bad.sampler}].output: {exc.message}",
                                Location(path=doc.path, track=name, key=exc.location.key)) from None
            tracks.append(track)
    return tracks


def _numbers(node: dict[str, Any], key: str, count: int, path: str, where: str) -> list[float]:
    value = node[key]
    if not isinstance(value, list) or len(value) != count or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise fail(path, f"{where}.{key}", f"expected {count} numbers")
    return [float(v) for v in value]


class _NoJointPose(Exception):
    """A node's ``matrix`` is no translation, rotation and scale (the spec requires one), or its ``rotation`` no
    rotation: the tracks still read."""


def _rest_pose(node: dict[str, Any], path: str, where: str, name: str) -> Rest:
    """The node's rest translation, rotation (w, x, y, z) and scale: its TRS properties, or its ``matrix``."""
    if "matrix" in node:
        # glTF matrices are column-major: the 16 numbers read row by row are the transpose.
        matrix = np.array(_numbers(node, "matrix", 16, path, where)).reshape(4, 4).T
        try:
            offsets, rotations, scales = decompose(matrix, [name])
        except InvalidDataError as exc:
            raise _NoJointPose(f"{path}: {where}.matrix: {exc.message}") from None
        return as_tuples(offsets[0], rotations[0], scales[0])
    offset = _numbers(node, "translation", 3, path, where) if "translation" in node else [0.0, 0.0, 0.0]
    rotation = [1.0, 0.0, 0.0, 0.0]
    if "rotation" in node:
        x, y, z, w = _numbers(node, "rotation", 4, path, where)
        length = float(np.sqrt(w * w + x * x + y * y + z * z))
        if not np.isfinite(length) or length == 0:
            raise _NoJointPose(f"{path}: {where}.rotation: expected a unit quaternion, got a zero or non-finite one")
        rotation = [w / length, x / length, y / length, z / length]
    scale = _numbers(node, "scale", 3, path, where) if "scale" in node else [1.0, 1.0, 1.0]
    return as_tuples(offset, rotation, scale)


def _hierarchy(doc: Document, tracks: list[Track], parents: list[int], names: NodePaths) -> Hierarchy | None:
    """The animated nodes and their ancestors, parent before child (for BVH and USD writers).

    None, with a :class:`RestPoseWarning`, when one of their ``matrix`` properties shears (or is otherwise no
    joint pose) or a ``rotation`` is zero: as for a USD skeleton's rest transforms, the tracks are read and the
    hierarchy is left out.
    """
    try:
        return _joints(doc, tracks, parents, names)
    except _NoJointPose as exc:
        warnings.warn(f"{exc}, so the node hierarchy is not kept for BVH or USD skeleton output",
                      RestPoseWarning, stacklevel=2)
        return None


def _joints(doc: Document, tracks: list[Track], parents: list[int], names: NodePaths) -> Hierarchy:
    track_of: dict[int, str] = {}
    for track in tracks:
        track_of.setdefault(track.source["gltf"].node, track.name)
    keep: set[int] = set()
    for node in track_of:
        while node != -1 and node not in keep:
            keep.add(node)
            node = parents[node]
    order = sorted(keep, key=names.depth)  # by depth, so parents precede children
    position = {node: i for i, node in enumerate(order)}
    nodes = doc.items("nodes")
    return Hierarchy(tuple(
        _joint(names[n], position.get(parents[n], -1), track_of.get(n),
               _rest_pose(nodes[n], doc.path, f"nodes[{n}]", names[n]))
        for n in order
    ))


def _joint(name: str, parent: int, track: str | None, rest: Rest) -> Joint:
    offset, rotation, scale = rest
    return Joint(name, parent, offset, track, rotation, scale)


def _clips(doc: Document, animations: Sequence[str]) -> list[Animation]:
    specs = doc.items("animations")
    indices = select_clips(doc, animations) if animations else list(range(len(specs)))
    parents = node_parents(doc)
    names = NodePaths(doc, parents)
    stat = os.stat(doc.path)
    clips = []
    for index in indices:
        if not isinstance(specs[index], dict):
            raise fail(doc.path, f"animations[{index}]", "expected an object")
        tracks = _tracks(doc, index, names)
        name = specs[index].get("name") if isinstance(specs[index].get("name"), str) else None
        source = {
            "format": "gltf",
            "gltf": GltfSource(os.path.abspath(doc.path), index, name, stat.st_size, stat.st_mtime_ns),
            "clip": name if name is not None else str(index),
            "frames_per_second": DEFAULT_FPS,
        }
        hierarchy = _hierarchy(doc, tracks, parents, names)
        if hierarchy is not None:
            source["hierarchy"] = hierarchy
        clips.append(Animation(tracks, time_codes_per_second=1.0, source=source))
    return clips


def read_clips(path: str, animations: Sequence[str] = ()) -> list[Animation]:
    """Every clip of `path`, or those that `animations` selects.

    Parameters
    ----------
    path : str
        A ``.gltf`` or ``.glb`` file (told apart by content).
    animations : sequence of str, optional
        Animation names, or decimal indices into the file's ``animations``, in the
        order wanted. Empty: every clip, in file order.

    Returns
    -------
    list of Animation
        One per clip, ``time_codes_per_second = 1`` (key times in seconds), with
        ``source["format"] = "gltf"``, ``source["clip"]`` (name, or index when unnamed),
        ``source["gltf"]`` (:class:`GltfSource`), ``source["frames_per_second"] = 30``
        and ``source["hierarchy"]``. A clip that animates only morph weights has no tracks.

    Raises
    ------
    InvalidDataError
        ``file: where: what``, e.g. ``a.gltf: animations[0].samplers[2].input: times must increase ...``.
    """
    return _clips(load(path), animations)


def read(path: str, animations: Sequence[str] = ()) -> Animation:
    """One clip of `path`: the only one, or the one `animations` selects.

    As :func:`read_clips`, but a file with several clips and no selection (or a
    selection of several) is refused, and the message lists the clips.
    """
    doc = load(path)
    specs = doc.items("animations")
    if not specs:
        raise InvalidDataError("the file has no animations", Location(path=path))
    clips = _clips(doc, animations)
    if len(clips) != 1:
        chosen = "selects" if animations else "has"
        known = ", ".join(clip_label(i, s) for i, s in enumerate(specs))
        raise InvalidDataError(f"the file {chosen} {len(clips)} animations; choose one with `animations` "
                               f"(animations: {known})", Location(path=path))
    return clips[0]
