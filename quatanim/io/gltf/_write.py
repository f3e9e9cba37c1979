"""Writing glTF: rewriting a source asset in place of its resampled channels, or creating one.

glTF -> glTF reloads the source file named in ``source["gltf"]`` and changes only what
the resampling changed: each resampled channel gets a new sampler with new accessors;
samplers, accessors and bufferViews that nothing references any more are dropped, every
reference is renumbered, and the remaining bytes are repacked into one buffer (4-byte
aligned, no orphaned bytes). Everything else (meshes, skins, materials, cameras, other
clips, weight channels, extensions, extras, unknown properties) is written back as read.
"""

from __future__ import annotations

import base64
import os
import struct
from typing import Any
from collections.abc import Callable, Iterator, Mapping, Sequence

import numpy as np
import orjson
from numpy.typing import NDArray

from ... import quat
from ..._version import __version__
from ...errors import InvalidDataError, Location, OutputError
from ...model import Animation, Track
from ..restpose import has_rest_rotation
from ._accessors import view_bytes
from ._document import CHUNK_BIN, CHUNK_JSON, GLB_MAGIC, Document, decode_data_uri, fail, load, resolve_uri
from ._evaluate import _record_matches
from ._read import CHANNELS, ChannelInterpolations, GltfSource, StepCurves

INTERPOLATION_OPTIONS = ("LINEAR", "STEP", "CUBICSPLINE")
#: The writer's `interpolation`: one for every channel, or one per glTF channel path (others LINEAR).
Interpolation = str | Mapping[str, str]
_XYZW = [1, 2, 3, 0]
_ALIGN = 4
_UNREPACKABLE = {"EXT_meshopt_compression", "KHR_meshopt_compression"}


class _Packer:
    """New accessors and their bytes, appended after the kept ones."""

    def __init__(self, tree: dict[str, Any]):
        self.tree = tree
        self.blobs: list[bytes] = []  # one per new bufferView, in order
        self.first_view = len(tree.setdefault("bufferViews", []))
        self._inputs: dict[bytes, int] = {}

    def view(self, data: bytes, extra: dict[str, Any] | None = None) -> int:
        views = self.tree["bufferViews"]
        views.append({"buffer": 0, "byteLength": len(data), **(extra or {})})
        self.blobs.append(data)
        return len(views) - 1

    def accessor(self, values: NDArray[np.float32], kind: str, bounds: bool = False) -> int:
        spec: dict[str, Any] = {"bufferView": self.view(values.tobytes()), "componentType": 5126,
                                "count": int(values.shape[0]), "type": kind}
        if bounds:
            spec["min"] = values.min(axis=0).astype(np.float64).tolist()
            spec["max"] = values.max(axis=0).astype(np.float64).tolist()
        accessors = self.tree.setdefault("accessors", [])
        accessors.append(spec)
        return len(accessors) - 1

    def times(self, seconds: NDArray[np.float64], track: str, interpolation: str = "LINEAR") -> int:
        stored = stored_seconds(seconds, track, interpolation)
        key = stored.tobytes()
        if key not in self._inputs:
            self._inputs[key] = self.accessor(stored.reshape(-1, 1), "SCALAR", bounds=True)
        return self._inputs[key]


def channel_interpolations(track: Track, interpolation: Interpolation = "LINEAR") -> dict[str, str]:
    """The sampler interpolation of each channel of `track` (glTF path -> ``LINEAR``, ``STEP``, ``CUBICSPLINE``).

    `interpolation` is the writer's option (one for every channel, or per path).
    A ``LINEAR`` channel that holds a STEP curve at the track's very times
    (``source["gltf_step"]``, recorded by :func:`sample_track` on what it resampled
    from a STEP sampler, or with ``step`` rotations) is written ``STEP``. A one-key
    ``CUBICSPLINE`` channel is written ``LINEAR`` (the spec wants two keys; one held
    key is the same curve). A track's own ``source["gltf_interpolation"]``
    (:class:`ChannelInterpolations`, while it describes the track) replaces `interpolation`.
    """
    held = track.source.get("gltf_step")
    stepped = held.paths if isinstance(held, StepCurves) and held.describes(track) else frozenset()
    fixed = track.source.get("gltf_interpolation")
    own = fixed.kinds if isinstance(fixed, ChannelInterpolations) and fixed.describes(track) else {}
    out = {}
    for path, (attribute, _) in CHANNELS.items():
        if getattr(track, attribute) is None:
            continue
        kind = interpolation if isinstance(interpolation, str) else interpolation.get(path, "LINEAR")
        if own:  # the track's own curve (reduced as a step curve, or kept as authored): not the file's option
            kind = own.get(path, "LINEAR")
        if kind == "LINEAR" and path in stepped:
            kind = "STEP"
        elif kind == "CUBICSPLINE" and len(track) < 2:
            kind = "LINEAR"
        out[path] = kind
    return out


def _time_rounding(interpolations: Mapping[str, str]) -> str:
    """How a track's times are stored: one input accessor for all its channels, rounded down if any is STEP."""
    return "STEP" if "STEP" in interpolations.values() else "LINEAR"


def stored_seconds(seconds: NDArray[np.float64], track: str, interpolation: str = "LINEAR") -> NDArray[np.float32]:
    """Key times as glTF stores them: float32 seconds, refused where negative or no longer increasing.

    A STEP key's time is rounded down, not to nearest: a key stored a hair after its time (1/60 s is) would
    leave the previous key showing at the key's own time.
    """
    if seconds.size and not float(np.abs(seconds).max()) <= np.finfo(np.float32).max:
        raise OutputError(f"times up to {float(np.abs(seconds).max()):.6g} s do not fit glTF's float32 seconds",
                          Location(track=track))
    stored = seconds.astype(np.float32) + np.float32(0.0)  # -0.0 would count as negative
    if interpolation == "STEP":
        late = stored.astype(np.float64) > seconds
        stored[late] = np.nextafter(stored[late], np.float32(-np.inf))
    if stored[0] < 0:
        raise OutputError(f"glTF times must be at least 0 s, got {float(stored[0]):.9g} s; resample from a start "
                          "at or after 0", Location(track=track))
    if stored.size > 1 and not (np.diff(stored) > 0).all():
        raise OutputError("sample times collide when stored as float32 seconds; use a larger step",
                          Location(track=track))
    return stored


def stored(animation: Animation, interpolation: Interpolation = "LINEAR") -> Animation:
    """`animation` as a written glTF holds its LINEAR or STEP channels, read back in float64.

    Times are the float32 seconds (so ``time_codes_per_second`` is 1; rounded down
    where any channel of the track is STEP, see :func:`channel_interpolations`) and values the
    float32 ones, rotations normalized (the rotation the stored quaternion stands for).
    Each track's ``source["storage"]`` is :data:`quatanim.hermitesearch.GLTF_STORAGE`, and
    ``source["resolves"]`` says that runtimes evaluate in float32 (three.js: Float32Array).
    A channel left as authored in the source asset holds the values it was read
    from, which are float32 already, so it is described as well. CUBICSPLINE
    curves are measured by :mod:`quatanim.hermitesearch` itself (`interpolation` changes
    nothing stored: it is taken as the writer takes it).
    """
    from ...hermitesearch import GLTF_STORAGE

    tracks = []
    for track in animation:
        rounding = _time_rounding(channel_interpolations(track, interpolation))
        times = stored_seconds(np.asarray(track.times) / animation.time_codes_per_second, track.name, rounding)
        values = {attribute: _channel_values(track, attribute)[0].astype(np.float64)
                  for attribute in ("rotations", "translations", "scales") if getattr(track, attribute) is not None}
        if "rotations" in values:
            values["rotations"] = quat.normalize(values["rotations"][:, [3, 0, 1, 2]])
        tracks.append(Track(track.name, times.astype(np.float64), values.get("rotations"), values.get("translations"),
                            source={"storage": dict(GLTF_STORAGE), "resolves": dict.fromkeys(values, "float32")},
                            scales=values.get("scales")))
    return Animation(tracks, 1.0, animation.metadata)


def _channel_values(track: Track, attribute: str) -> tuple[NDArray[np.float32], str]:
    values = getattr(track, attribute)
    if attribute == "rotations":
        unit = quat.make_continuous(quat.normalize(values))
        return np.ascontiguousarray(unit[:, _XYZW], dtype=np.float32), "VEC4"
    return _as_float32(values, track.name, attribute), "VEC3"


def _as_float32(values: NDArray[np.float64], track: str, attribute: str) -> NDArray[np.float32]:
    """`values` as float32, refused where float32 cannot hold them (they would be written as infinities)."""
    big = np.abs(values) > np.finfo(np.float32).max
    if big.any():
        key = int(np.flatnonzero(big.any(axis=-1))[0])
        raise OutputError(f"{attribute} up to {float(np.abs(values).max()):.6g} do not fit glTF's float32 "
                          f"(at most {float(np.finfo(np.float32).max):.6g})", Location(track=track, key=key))
    return np.ascontiguousarray(values, dtype=np.float32)


def _cubic_values(track: Track, attribute: str, time_codes_per_second: float) -> tuple[NDArray[np.float32], str]:
    """CUBICSPLINE outputs: (in-tangent, value, out-tangent) per key.

    Values and tangents come from :func:`quatanim.hermitesearch.keys_of`; rotations keep
    the signs the tangents were taken with (re-signing a key alone would break its segments).
    """
    from ...hermitesearch import keys_of

    values, in_tangents, out_tangents = keys_of(track, attribute, time_codes_per_second)
    triples = np.stack([in_tangents, values, out_tangents], axis=1).reshape(-1, values.shape[1])
    if attribute == "rotations":
        return np.ascontiguousarray(triples[:, _XYZW], dtype=np.float32), "VEC4"
    return _as_float32(triples, track.name, f"{attribute} and their tangents"), "VEC3"


def _new_sampler(packer: _Packer, animation: Animation, track: Track, path: str,
                 interpolations: Mapping[str, str]) -> dict:
    """A sampler for the `path` channel of `track` (`interpolations`: from :func:`channel_interpolations`)."""
    seconds = np.asarray(track.times) / animation.time_codes_per_second
    attribute = CHANNELS[path][0]
    interpolation = interpolations[path]
    if interpolation == "CUBICSPLINE":
        values, kind = _cubic_values(track, attribute, animation.time_codes_per_second)
    else:
        values, kind = _channel_values(track, attribute)
    return {"input": packer.times(seconds, track.name, _time_rounding(interpolations)),
            "interpolation": interpolation, "output": packer.accessor(values, kind)}


# --- references, for dropping and renumbering ------------------------------------------------------


def _slots(tree: dict[str, Any], refs: Sequence[tuple[str, ...]]) -> Iterator[tuple[Any, Any]]:
    """(container, key) for every value found at the paths in `refs` (``*`` = every item or key)."""
    def walk(node: Any, parts: tuple[str, ...]) -> Iterator[tuple[Any, Any]]:
        if not parts or not isinstance(node, (dict, list)):
            return
        head, rest = parts[0], parts[1:]
        if head == "*":
            keys: Any = range(len(node)) if isinstance(node, list) else list(node)
        else:
            keys = [head] if isinstance(node, dict) and head in node else []
        for key in keys:
            if rest:
                yield from walk(node[key], rest)
            elif isinstance(node[key], int) and not isinstance(node[key], bool):
                yield node, key

    for ref in refs:
        yield from walk(tree, ref)


_ACCESSOR_REFS = (
    ("meshes", "*", "primitives", "*", "attributes", "*"), ("meshes", "*", "primitives", "*", "indices"),
    ("meshes", "*", "primitives", "*", "targets", "*", "*"), ("skins", "*", "inverseBindMatrices"),
    ("animations", "*", "samplers", "*", "input"), ("animations", "*", "samplers", "*", "output"),
    ("nodes", "*", "extensions", "EXT_mesh_gpu_instancing", "attributes", "*"),
)
_VIEW_REFS = (
    ("accessors", "*", "bufferView"), ("accessors", "*", "sparse", "indices", "bufferView"),
    ("accessors", "*", "sparse", "values", "bufferView"), ("images", "*", "bufferView"),
    ("meshes", "*", "primitives", "*", "extensions", "KHR_draco_mesh_compression", "bufferView"),
)


def _referenced(tree: dict[str, Any], refs: Sequence[tuple[str, ...]]) -> set[int]:
    return {container[key] for container, key in _slots(tree, refs)}


def _drop(doc: Document, key: str, refs: Sequence[tuple[str, ...]], dropped: set[int]) -> None:
    """Remove ``tree[key][i]`` for i in `dropped` and renumber every reference to the rest."""
    if not dropped:
        return
    tree = doc.tree
    items = doc.items(key)
    remap: dict[int, int] = {}
    kept: list[Any] = []
    for index, item in enumerate(items):
        if index not in dropped:
            remap[index] = len(kept)
            kept.append(item)
    for container, slot in _slots(tree, refs):
        if container[slot] not in remap:
            raise fail(doc.path, key, f"a reference to {key} index {container[slot]} is out of range "
                                      f"(the file has {len(items)})")
    tree[key] = kept
    for container, slot in _slots(tree, refs):
        container[slot] = remap[container[slot]]


# --- glTF -> glTF ------------------------------------------------------------------------------------


def _source_of(animations: Sequence[Animation]) -> GltfSource | None:
    sources = [a.source.get("gltf") if a.source.get("format") == "gltf" else None for a in animations]
    if all(s is None for s in sources):
        return None
    paths = {s.path if isinstance(s, GltfSource) else None for s in sources}
    if len(paths) != 1:
        raise OutputError("cannot write clips from different files (or glTF with other formats) into one glTF")
    return sources[0]


def _replace_channels(tree: dict[str, Any], animation: Animation, packer: _Packer, interpolation: Interpolation,
                      new_node: Callable[[Track], int]) -> None:
    clip = tree["animations"][animation.source["gltf"].clip_index]
    samplers, channels = clip.setdefault("samplers", []), clip.setdefault("channels", [])
    for track in animation:
        record = track.source.get("gltf")
        node = record.node if record is not None else new_node(track)
        interpolations = channel_interpolations(track, interpolation)
        for path in interpolations:
            channel = record.channel(path) if record is not None else None
            if channel is not None and _record_matches(track, channel) and (
                    interpolations[path] in (channel.interpolation, "LINEAR")):
                continue  # not resampled (nor asked to step): the authored sampler stays
            samplers.append(_new_sampler(packer, animation, track, path, interpolations))
            if channel is not None:
                channels[channel.channel]["sampler"] = len(samplers) - 1
            else:
                channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})
    used = sorted({c["sampler"] for c in channels if isinstance(c, dict) and isinstance(c.get("sampler"), int)})
    remap = {old: new for new, old in enumerate(used)}
    clip["samplers"] = [samplers[i] for i in used]
    for channel in channels:
        channel["sampler"] = remap[channel["sampler"]]


def _check_source(source: GltfSource) -> None:
    try:
        stat = os.stat(source.path)
    except OSError:
        raise OutputError("the glTF file the animation was read from is gone", Location(path=source.path)) from None
    if (stat.st_size, stat.st_mtime_ns) != (source.size, source.mtime_ns):
        raise OutputError("the glTF file the animation was read from changed since it was read",
                          Location(path=source.path))


def _check_interpolation(interpolation: Any) -> None:
    choices = ", ".join(map(repr, INTERPOLATION_OPTIONS))
    if isinstance(interpolation, str):
        if interpolation not in INTERPOLATION_OPTIONS:
            raise InvalidDataError(f"Expected `interpolation` to be one of {choices}, got {interpolation!r}.")
        return
    if not isinstance(interpolation, Mapping) or not set(interpolation) <= set(CHANNELS) or not all(
            isinstance(v, str) and v in INTERPOLATION_OPTIONS for v in interpolation.values()):
        raise InvalidDataError(f"Expected `interpolation` to be one of {choices}, or a mapping from "
                               f"{', '.join(map(repr, CHANNELS))} to one of them, got {interpolation!r}.")


def check(animations: Sequence[Animation], interpolation: Interpolation = "LINEAR") -> GltfSource | None:
    """Refuse what cannot be written, before any work; return the source asset to rewrite, if any."""
    _check_interpolation(interpolation)
    if not animations:
        raise OutputError("nothing to write: no animation")
    source = _source_of(animations)
    if source is not None:
        _check_source(source)
    return source


#: Top-level arrays a rewrite appends to, drops items of or renumbers.
_REWRITTEN_ARRAYS = ("accessors", "bufferViews", "buffers", "animations", "nodes", "images")


def _rewrite(source: GltfSource, animations: Sequence[Animation],
             interpolation: Interpolation) -> tuple[Document, _Packer]:
    doc = load(source.path)
    tree = doc.tree
    unsafe = sorted(set(tree.get("extensionsUsed") or ()) & _UNREPACKABLE)
    if unsafe:
        # Their bufferViews point into a second, compressed buffer: merging buffers would break them.
        raise OutputError(f"cannot rewrite a glTF that uses {', '.join(unsafe)}; decompress it first",
                          Location(path=source.path))
    for key in _REWRITTEN_ARRAYS:  # what the rewrite appends to or renumbers: refused here if it is no array
        doc.items(key)
    animation_accessors = _referenced(tree, _ACCESSOR_REFS[4:6])
    views_before = _referenced(tree, _VIEW_REFS)
    packer = _Packer(tree)
    nodes = tree.setdefault("nodes", [])

    def new_node(track: Track) -> int:
        nodes.append({"name": track.name})
        return len(nodes) - 1

    for animation in animations:
        _replace_channels(tree, animation, packer, interpolation, new_node)
    still = _referenced(tree, _ACCESSOR_REFS)
    _drop(doc, "accessors", _ACCESSOR_REFS, animation_accessors - still)
    orphaned = views_before - _referenced(tree, _VIEW_REFS)
    packer.first_view -= len({v for v in orphaned if v < packer.first_view})
    _drop(doc, "bufferViews", _VIEW_REFS, orphaned)
    return doc, packer


# --- creating --------------------------------------------------------------------------------------


def _named(name: str, joint: bool = False) -> dict[str, Any]:
    """A new node named after a track or joint: a glTF node path read earlier gives its last segment, and so
    does a joint's USD joint path (``hip/knee``: the node is under its parent's); any other name is kept whole
    (a JSON track ``L/hand`` is not ``R/hand``'s namesake)."""
    if name.startswith("/"):
        name = name.rsplit("/", 1)[-1]
        stem, _, channel = name.rpartition(":")
        if stem and channel in CHANNELS:  # one channel of a node read from glTF (``/arm:rotation``)
            name = stem
        base, _, index = name.rpartition("#")
        if index.isdigit():
            name = base
    elif joint and "/" in name:
        name = name.rsplit("/", 1)[-1]
    return {"name": name} if name else {}  # an unnamed node read earlier stays unnamed


def _hierarchy_nodes(hierarchy: Any, nodes: list[dict[str, Any]], roots: list[int]) -> dict[str, int]:
    """One node per joint of `hierarchy` (if any), children under parents; returns track name -> node."""
    node_of: dict[str, int] = {}
    for joint in getattr(hierarchy, "joints", ()):
        node = _named(joint.name, joint=True)
        # The rest pose stays on the node: glTF holds it for every channel the clip does not animate.
        if any(joint.offset):
            node["translation"] = [float(v) for v in joint.offset]
        if has_rest_rotation(joint):
            w, x, y, z = joint.rotation
            node["rotation"] = [float(x), float(y), float(z), float(w)]
        if joint.scale != (1.0, 1.0, 1.0):
            node["scale"] = [float(v) for v in joint.scale]
        nodes.append(node)
        index = len(nodes) - 1
        if joint.parent < 0:
            roots.append(index)
        else:
            nodes[joint.parent].setdefault("children", []).append(index)
        if joint.track is not None:
            node_of[joint.track] = index
    return node_of


def _create(animations: Sequence[Animation], interpolation: Interpolation) -> tuple[Document, _Packer]:
    tree: dict[str, Any] = {"asset": {"generator": f"quatanim {__version__}", "version": "2.0"}, "scene": 0,
                            "scenes": [{"nodes": []}], "nodes": [], "animations": []}
    nodes, roots = tree["nodes"], tree["scenes"][0]["nodes"]
    node_of = _hierarchy_nodes(animations[0].source.get("hierarchy"), nodes, roots)
    packer = _Packer(tree)
    for number, animation in enumerate(animations):
        clip: dict[str, Any] = {"name": str(animation.source.get("clip", f"clip{number}")), "channels": [],
                                "samplers": []}
        for track in animation:
            if track.name not in node_of:
                nodes.append(_named(track.name))
                node_of[track.name] = len(nodes) - 1
                roots.append(len(nodes) - 1)
            interpolations = channel_interpolations(track, interpolation)
            for path in interpolations:
                clip["samplers"].append(_new_sampler(packer, animation, track, path, interpolations))
                clip["channels"].append({"sampler": len(clip["samplers"]) - 1,
                                         "target": {"node": node_of[track.name], "path": path}})
        if clip["channels"]:
            tree["animations"].append(clip)
    if not tree["animations"]:
        raise OutputError("nothing to write: no track has keys")
    return Document("", tree), packer


# --- bytes -----------------------------------------------------------------------------------------


def _embed_images(doc: Document, packer: _Packer, binary: bool, out_dir: str) -> None:
    """Data-URI images go into the binary chunk of a .glb; relative image URIs follow the new location.

    Image files are not read, but their URIs obey the rules of :func:`resolve_uri`.
    """
    base = os.path.dirname(os.path.abspath(doc.path)) if doc.path else out_dir
    for index, image in enumerate(doc.tree.get("images", [])):
        uri = image.get("uri") if isinstance(image, dict) else None
        if not isinstance(uri, str):
            continue
        if uri.startswith("data:"):
            if binary:
                mime = uri[5:].split(";", 1)[0].split(",", 1)[0] or "application/octet-stream"
                image["bufferView"] = packer.view(decode_data_uri(uri, doc.path, f"images[{index}]"))
                image["mimeType"] = image.get("mimeType", mime)
                del image["uri"]
        elif doc.path:
            # The same rules as for buffers: a remote, absolute or escaping reference is not carried along.
            target = resolve_uri(doc.path, uri, f"images[{index}].uri")
            if base != out_dir:
                from urllib.parse import quote

                image["uri"] = quote(os.path.relpath(target, out_dir).replace(os.sep, "/"))


def _pack(doc: Document, packer: _Packer) -> bytes:
    """One buffer holding every bufferView's bytes, 4-byte aligned, and the views pointed into it."""
    views = doc.tree["bufferViews"]
    parts, offset = [], 0
    for index, view in enumerate(views):
        if index < packer.first_view:
            data = bytes(view_bytes(doc, index, f"bufferViews[{index}]")[0])
        else:
            data = packer.blobs[index - packer.first_view]
        padding = -offset % _ALIGN
        parts.append(b"\0" * padding)
        offset += padding
        view["buffer"] = 0
        view["byteOffset"] = offset
        parts.append(data)
        offset += len(data)
    return b"".join(parts)


def _buffer_spec(doc: Document, length: int) -> dict[str, Any]:
    old = doc.tree.get("buffers") or [{}]
    spec = {k: v for k, v in old[0].items() if k not in ("uri", "byteLength")} if isinstance(old[0], dict) else {}
    return {**spec, "byteLength": length}


def encode(animations: Sequence[Animation], binary: bool, out_dir: str,
           interpolation: Interpolation = "LINEAR") -> bytes:
    """The bytes of a .glb (`binary`) or .gltf file holding `animations`."""
    source = check(animations, interpolation)
    doc, packer = _rewrite(source, animations, interpolation) if source else _create(animations, interpolation)
    _embed_images(doc, packer, binary, out_dir)
    blob = _pack(doc, packer)
    buffer = _buffer_spec(doc, len(blob))
    if not binary:
        buffer["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
    doc.tree["buffers"] = [buffer]
    if binary:
        text = orjson.dumps(doc.tree)
        text += b" " * (-len(text) % 4)
        blob += b"\0" * (-len(blob) % 4)
        total = 12 + 8 + len(text) + 8 + len(blob)
        return b"".join([struct.pack("<4sII", GLB_MAGIC, 2, total), struct.pack("<II", len(text), CHUNK_JSON), text,
                         struct.pack("<II", len(blob), CHUNK_BIN), blob])
    return orjson.dumps(doc.tree, option=orjson.OPT_INDENT_2) + b"\n"
