"""UsdSkel: SkelAnimation joints as tracks, and back; a Hierarchy as a new SkelRoot.

Each joint of a ``UsdSkel.Animation`` with time-sampled ``rotations``,
``translations`` and/or ``scales`` is a track named
``<animation prim path>[<joint path>]``, e.g. ``/Root/Skeleton/Animation[joint1/joint2]``.
"""

from __future__ import annotations

import warnings

import numpy as np

from ...errors import InvalidDataError, Location, QuatanimError
from ...model import Animation, Hierarchy, Joint, Track
from ..restpose import RestPoseWarning, as_tuples, compose, decompose, rest_parts
from .records import SkelSource
from .stage import unique_path
from .vt import VECTOR3_TYPES, Origin, author_samples, vt_array, xyzw
from .xformops import attribute_values, check_depth




#: customData key of a SkelAnimation quatanim wrote: its joints' track names, in joint order.
NAMES_KEY = "quatanim:trackNames"

__all__ = ["author_skel_animation", "author_skeleton", "shared_time_groups", "skel_tracks", "skeleton_hierarchy"]

#: The value types of a SkelAnimation quatanim creates (from a Hierarchy), per channel.
NEW_SKELETON_TYPES = {"rotations": "quatf[]", "translations": "float3[]", "scales": "half3[]"}
#: channel -> (width, types allowed by the UsdSkel schema and its precisions)
_CHANNELS = {
    "rotations": (4, frozenset({"quatf[]", "quatd[]", "quath[]"})),
    "translations": (3, frozenset(f"{t}[]" for t in VECTOR3_TYPES)),
    "scales": (3, frozenset(f"{t}[]" for t in VECTOR3_TYPES)),
}


def _animated_channels(anim, display: str) -> dict:
    channels = {}
    for channel, attr in (("rotations", anim.GetRotationsAttr()), ("translations", anim.GetTranslationsAttr()),
                          ("scales", anim.GetScalesAttr())):
        if not attr or attr.GetNumTimeSamples() == 0:
            continue
        # The schema declares the type, so GetTypeName() is quatf[] even where a file authors float3[]:
        # the strongest opinion's own type is what the values have.
        stack = attr.GetPropertyStack()
        type_name = str(stack[0].typeName) if stack else str(attr.GetTypeName())
        if type_name not in _CHANNELS[channel][1]:
            raise InvalidDataError(
                f"{attr.GetPath()} has values of type {type_name}; "
                f"a SkelAnimation's {channel} are {', '.join(sorted(_CHANNELS[channel][1]))}",
                Location(path=display),
            )
        channels[channel] = attr
    return channels


def _samples(attr, times: list[float], width: int, joint_count: int, display: str) -> np.ndarray:
    """(T, J, width) float64 values of an array attribute at `times`."""
    samples = []
    for t, value in zip(times, attribute_values(attr, times, display), strict=True):
        arr = np.asarray(value, dtype=np.float64)  # Vt arrays read as numpy
        if arr.size != joint_count * width:
            raise InvalidDataError(
                f"{attr.GetPath()} at time {t:g} has {arr.size // width} entries for {joint_count} joints",
                Location(path=display),
            )
        samples.append(arr.reshape(joint_count, width))
    return np.stack(samples)


def skel_tracks(prim, display: str, UsdSkel) -> list[Track]:
    """One track per joint of a SkelAnimation with animated channels."""
    anim = UsdSkel.Animation(prim)
    joints = [str(j) for j in (anim.GetJointsAttr().Get() or [])]
    channels = _animated_channels(anim, display)
    if not channels or not joints:
        return []
    check_depth(prim, display)
    times = sorted({t for attr in channels.values() for t in attr.GetTimeSamples()})
    arrays = {}
    for channel, attr in channels.items():
        arrays[channel] = _samples(attr, times, _CHANNELS[channel][0], len(joints), display)
    if "rotations" in arrays:
        arrays["rotations"] = arrays["rotations"][..., [3, 0, 1, 2]]
    types = tuple((c, str(a.GetTypeName())) for c, a in channels.items())
    prim_path = str(prim.GetPath())
    names = [f"{prim_path}[{joint}]" for joint in joints]
    custom = prim.GetCustomData().get(NAMES_KEY)  # GetCustomDataByKey would split the key at ":"
    if custom is not None and len(custom) == len(joints) and len(set(custom)) == len(joints) and all(custom):
        names = [str(name) for name in custom]

    def column(channel: str, index: int) -> np.ndarray | None:
        return arrays[channel][:, index] if channel in arrays else None

    tracks = []
    for index, joint in enumerate(joints):
        record = SkelSource(prim_path, joint, index, len(joints), types)
        try:
            tracks.append(Track(
                names[index], np.asarray(times, dtype=np.float64),
                rotations=column("rotations", index), translations=column("translations", index),
                scales=column("scales", index), source={"usd": record},
            ))
        except QuatanimError as exc:
            raise exc.at(path=display) from None
    return tracks


def on_shared_times(tracks: list[Track]) -> list[Track]:
    """The joints of one SkelAnimation on one set of times: the union of their key times.

    A SkelAnimation stores every joint at the same time samples. Joints keyed at
    different times (reduced keys, say) are each evaluated at the union by slerp
    and linear translation and scale, holding their ends: exactly the curve USD
    itself interpolates between a joint's own keys, so nothing changes on screen.
    """
    if all(len(t) == len(tracks[0]) and np.array_equal(t.times, tracks[0].times) for t in tracks[1:]):
        return tracks
    union = np.unique(np.concatenate([t.times for t in tracks]))
    return [t.sample(union, method="slerp", extrapolate="hold", translation="linear") for t in tracks]


def shared_time_groups(animation: Animation) -> list[list[int]]:
    """Indices of `animation`'s tracks that a USD file holds on one set of time samples (no pxr).

    The joints of one SkelAnimation share its time samples: those read from one
    (``SkelSource``) when the animation is written back into its own stage, or
    the joints of ``source["hierarchy"]`` when a new skeleton is created. Groups
    of one track are left out (nothing is shared).
    """
    from .records import StageSource

    derived = animation.source.get("format") == "usd" and isinstance(animation.source.get("usd"), StageSource)
    groups: dict[str, list[int]] = {}
    if derived:
        for index, track in enumerate(animation.tracks):
            record = track.source.get("usd")
            if isinstance(record, SkelSource):
                groups.setdefault(record.prim, []).append(index)
    else:
        hierarchy = animation.source.get("hierarchy")
        joints = {j.track for j in hierarchy.joints} if isinstance(hierarchy, Hierarchy) else set()
        groups[""] = [index for index, track in enumerate(animation.tracks) if track.name in joints]
    return [group for group in groups.values() if len(group) > 1]


def author_skel_animation(layer, tracks: list[Track], stage, spec_for, display: str, output: str) -> None:
    """Replace the samples of one SkelAnimation by its joints' tracks (all on one grid).

    Joints left out (by a track selection) keep USD's own values at the new times.
    `spec_for(layer, prim, name, type_name)` returns the cleared attribute path. `display` names the
    input (its own values are read), `output` the file written.
    """
    tracks = on_shared_times(tracks)
    record: SkelSource = tracks[0].source["usd"]
    times = tracks[0].times
    count = record.joint_count
    for channel, type_name in record.types:
        width = _CHANNELS[channel][0]
        values = np.zeros((len(times), count, width))
        present = np.zeros(count, dtype=bool)
        for track in tracks:
            data = getattr(track, channel)
            if data is not None:
                index = track.source["usd"].joint_index
                values[:, index] = xyzw(data) if channel == "rotations" else data
                present[index] = True
        if not present.all():
            attr = stage.GetPrimAtPath(record.prim).GetAttribute(channel)
            # Vt arrays of quaternions are (x, y, z, w), like `values`.
            values[:, ~present] = _samples(attr, times.tolist(), width, count, display)[:, ~present]
        names: list[str | None] = [None] * count
        for track in tracks:
            names[track.source["usd"].joint_index] = track.name
        author_samples(layer, spec_for(layer, record.prim, channel, type_name), times, type_name, values,
                       Origin(output, channel, names))


# --- a Hierarchy as a new skeleton ------------------------------------------------------------


def joint_paths(hierarchy: Hierarchy) -> list[str]:
    """UsdSkel joint paths (``hip/knee``) from the joint names, made valid identifiers and unique per parent.

    A name that is already a joint path (read from USD) contributes its last element.
    """
    from pxr import Tf

    paths: list[str] = []
    used: set[str] = set()
    for joint in hierarchy.joints:
        base = Tf.MakeValidIdentifier(joint.name.rsplit("/", 1)[-1] or joint.name)
        paths.append(unique_path(base if joint.parent < 0 else f"{paths[joint.parent]}/{base}", used))
    return paths


def _rest_matrices(hierarchy: Hierarchy) -> np.ndarray:
    """Local rest transforms (J, 4, 4), row-vector USD matrices: each joint's rest ``T R S``."""
    return compose(*rest_parts(hierarchy.joints)).transpose(0, 2, 1)


def _world_matrices(hierarchy: Hierarchy, local: np.ndarray) -> np.ndarray:
    world = np.empty_like(local)
    for index, joint in enumerate(hierarchy.joints):  # one product per joint, not per sample
        world[index] = local[index] if joint.parent < 0 else local[index] @ world[joint.parent]
    return world


def _joint_channels(animation: Animation, hierarchy: Hierarchy, times: np.ndarray) -> dict[str, np.ndarray]:
    """(T, J, width) rotations (x, y, z, w), translations and scales for every joint.

    A channel a joint's track lacks (every channel of a joint without one) holds the joint's rest value.
    """
    offsets, rest_rotations, rest_scales = rest_parts(hierarchy.joints)
    shape = (len(times), len(hierarchy.joints))
    rotations = np.broadcast_to(xyzw(rest_rotations), (*shape, 4)).copy()
    translations = np.broadcast_to(offsets, (*shape, 3)).copy()
    scales = np.broadcast_to(rest_scales, (*shape, 3)).copy()
    by_name = {track.name: track for track in animation.tracks}
    for index, joint in enumerate(hierarchy.joints):
        track = by_name.get(joint.track) if joint.track is not None else None
        if track is None:
            continue
        if track.rotations is not None:
            rotations[:, index] = xyzw(track.rotations)
        if track.translations is not None:
            translations[:, index] = track.translations
        if track.scales is not None:
            scales[:, index] = track.scales
    # UsdSkel poses a joint only when all three channels are there: rest scales (of 1, mostly) are written too.
    return {"rotations": rotations, "translations": translations, "scales": scales}


def author_skeleton(layer, animation: Animation, hierarchy: Hierarchy, Sdf, display: str) -> None:
    """``/Root`` as a SkelRoot with ``Skeleton`` and ``Skeleton/Animation`` for `hierarchy`.

    Joint paths come from the hierarchy, rest and bind transforms from its
    rest poses (offset, rotation, scale), and the SkelAnimation holds every joint's rotations and
    translations and scales on the tracks' grid (rest values where tracks have none: UsdSkel needs all three). A
    joint without a track holds its rest pose. The track names are kept in the
    SkelAnimation's ``customData["quatanim:trackNames"]`` and read back from there.
    """
    from pxr import Vt

    by_name = {track.name: track for track in animation.tracks}
    animated = on_shared_times([by_name[j.track] for j in hierarchy.joints if j.track in by_name])
    joints = {track.name for track in animated}
    animation = animation.replace_tracks([*animated, *(t for t in animation.tracks if t.name not in joints)])
    times = animated[0].times if animated else np.zeros(1)  # a pose without animation: one sample at 0
    paths = joint_paths(hierarchy)
    rest = _rest_matrices(hierarchy)
    root = layer.GetPrimAtPath("/Root")
    root.typeName = "SkelRoot"
    skeleton = Sdf.PrimSpec(root, "Skeleton", Sdf.SpecifierDef, "Skeleton")
    skeleton.SetInfo("apiSchemas", Sdf.TokenListOp.CreateExplicit(["SkelBindingAPI"]))
    anim = Sdf.PrimSpec(skeleton, "Animation", Sdf.SpecifierDef, "SkelAnimation")

    def uniform(spec, name: str, type_name, value) -> None:
        attr = Sdf.AttributeSpec(spec, name, type_name, variability=Sdf.VariabilityUniform)
        attr.default = value

    uniform(skeleton, "joints", Sdf.ValueTypeNames.TokenArray, paths)
    uniform(skeleton, "restTransforms", Sdf.ValueTypeNames.Matrix4dArray, vt_array("matrix4d", rest))
    uniform(skeleton, "bindTransforms", Sdf.ValueTypeNames.Matrix4dArray,
            vt_array("matrix4d", _world_matrices(hierarchy, rest)))
    rel = Sdf.RelationshipSpec(skeleton, "skel:animationSource", custom=False)
    rel.targetPathList.explicitItems = [anim.path]
    uniform(anim, "joints", Sdf.ValueTypeNames.TokenArray, paths)
    anim.SetInfo("customData", {NAMES_KEY: Vt.StringArray([j.track or j.name for j in hierarchy.joints])})
    for channel, values in _joint_channels(animation, hierarchy, times).items():
        type_name = NEW_SKELETON_TYPES[channel]
        attr = Sdf.AttributeSpec(anim, channel, Sdf.ValueTypeNames.Find(type_name))
        author_samples(layer, attr.path, times, type_name, values,
                       Origin(display, channel, [joint.track for joint in hierarchy.joints]))


# --- a Skeleton as a Hierarchy ----------------------------------------------------------------


def _stored_names(anim, joints: list[str]) -> dict[str, str]:
    """Anim joint path -> the name quatanim stored for it (``customData``), where stored and usable."""
    anim_joints = [str(j) for j in (anim.GetJointsAttr().Get() or [])]
    custom = anim.GetPrim().GetCustomData().get(NAMES_KEY)
    if custom is None or len(custom) != len(anim_joints) or len(set(custom)) != len(custom) or not all(custom):
        return {}
    stored = dict(zip(anim_joints, (str(name) for name in custom), strict=True))
    # The stored names replace the joint paths only if every joint's name stays unique.
    names = [stored.get(joint, joint) for joint in joints]
    return stored if len(set(names)) == len(names) else {}


def _held_channels(anim, joints: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Channel -> (joint indices, values (k, width)) a SkelAnimation holds without time samples.

    A joint the animation covers takes such a channel's value, not its rest transform's part.

    Raises
    ------
    InvalidDataError
        If such a channel has another number of entries than the animation has joints, or a zero rotation.
    """
    anim_joints = [str(j) for j in (anim.GetJointsAttr().Get() or [])]
    index = {joint: i for i, joint in enumerate(joints)}
    covered = np.array([index.get(joint, -1) for joint in anim_joints], dtype=np.intp)
    held = {}
    for channel, attr in (("rotations", anim.GetRotationsAttr()), ("translations", anim.GetTranslationsAttr()),
                          ("scales", anim.GetScalesAttr())):
        if not attr or attr.GetNumTimeSamples() != 0 or not attr.HasAuthoredValue():
            continue
        width = _CHANNELS[channel][0]
        values = np.asarray(attr.Get(), dtype=np.float64)
        if values.size != width * len(anim_joints):
            raise InvalidDataError(f"{attr.GetPath()} has {values.size // width} entries for {len(anim_joints)} "
                                   "joints")
        values = values.reshape(-1, width)
        if channel == "rotations":
            norms = np.linalg.norm(values, axis=1, keepdims=True)
            if not np.all(np.isfinite(norms) & (norms > 0)):
                raise InvalidDataError(f"{attr.GetPath()} holds a zero or non-finite rotation")
            values = values[:, [3, 0, 1, 2]] / norms
        keep = covered >= 0
        held[channel] = (covered[keep], values[keep])
    return held


def _rest_poses(skeleton, anim, joints: list[str], display: str) -> list | None:
    """Each joint's rest (offset, rotation, scale): its ``restTransforms`` entry, with the channels its
    SkelAnimation holds unanimated put in (identity where no rest transforms are authored).

    None, with a warning, where that is no joint pose (a rest transform shears): the file still resamples
    into itself, but no other hierarchy can be made from it.
    """
    rest = skeleton.GetRestTransformsAttr().Get()
    count = len(joints)
    try:
        if rest is not None and len(rest) == count:
            try:
                # USD matrices act on row vectors: their transposes act on columns.
                parts = list(decompose(np.asarray(rest, dtype=np.float64).transpose(0, 2, 1), joints))
            except InvalidDataError as exc:
                raise InvalidDataError(f"{skeleton.GetPath()}.restTransforms: {exc.message}") from None
        else:
            parts = [np.zeros((count, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (count, 1)), np.ones((count, 3))]
        held = _held_channels(anim, joints)
    except InvalidDataError as exc:
        warnings.warn(f"{display}: {exc.message}, so the skeleton is not kept for BVH, glTF or new USD skeleton "
                      "output", RestPoseWarning, stacklevel=2)
        return None
    slot = {"translations": 0, "rotations": 1, "scales": 2}
    for channel, (indices, values) in held.items():
        parts[slot[channel]][indices] = values
    return [as_tuples(*row) for row in zip(*parts, strict=True)]


def skeleton_hierarchy(skeletons: list, tracks: list[Track], display: str = "") -> Hierarchy | None:
    """The :class:`Hierarchy` of the one Skeleton whose animation the tracks came from, else None.

    Joint names are the names quatanim stored in the SkelAnimation's ``customData`` when it wrote the
    file (so that names round-trip exactly), else the skeleton's joint paths (``hip/knee``: unique where
    last names repeat). Parents come from those paths, each joint's rest offset, rotation and scale from
    its ``restTransforms`` entry (identity where none are authored; a channel the SkelAnimation holds
    without time samples overrides it, as UsdSkel poses the joint with that value), and each joint names
    the track its SkelAnimation gives it. Several bound skeletons, a topology whose parents do not come
    before their children, no animation read from, or a rest transform that is no joint pose (it shears,
    with a :class:`RestPoseWarning`): None.
    """
    from pxr import UsdSkel

    by_joint: dict[tuple[str, str], str] = {}
    for track in tracks:
        record = track.source.get("usd")
        if isinstance(record, SkelSource):
            by_joint[(record.prim, record.joint)] = track.name
    bound = []
    for prim in skeletons:
        anim = UsdSkel.BindingAPI(prim).GetInheritedAnimationSource()
        if anim and any(key[0] == str(anim.GetPath()) for key in by_joint):
            bound.append((prim, anim))
    if len(bound) != 1:
        return None
    prim, anim = bound[0]
    anim_path = str(anim.GetPath())
    skeleton = UsdSkel.Skeleton(prim)
    joints = [str(j) for j in (skeleton.GetJointsAttr().Get() or [])]
    topology = UsdSkel.Topology(joints)
    valid, _ = topology.Validate()
    parents = list(topology.GetParentIndices())
    if not valid or any(parent >= index for index, parent in enumerate(parents)):
        return None
    stored = _stored_names(UsdSkel.Animation(anim.GetPrim()), joints)
    poses = _rest_poses(skeleton, UsdSkel.Animation(anim.GetPrim()), joints, display)
    if poses is None:
        return None
    return Hierarchy(tuple(
        Joint(stored.get(joint, joint), int(parent), offset, by_joint.get((anim_path, joint)), rotation, scale)
        for joint, parent, (offset, rotation, scale) in zip(joints, parents, poses, strict=True)
    ))
