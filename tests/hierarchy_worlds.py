"""Independent world transforms of joints in glTF (pygltflib + scipy), USD (UsdSkel) and BVH (own FK).

Each returns ``{key: (T, 4, 4)}`` column-vector world matrices at the given times, keyed by the joint's
path of names from its root (a tuple; an unnamed glTF node is its rounded local offset), so joints of
the same skeleton match across formats whatever order or index each file gives them. Joints that look
alike by that key (unnamed siblings at one place) are None: not comparable.
"""

from __future__ import annotations

import re

import numpy as np
from scipy.spatial.transform import Rotation

from helpers import gltf_channels, gltf_evaluate

_UNNAMED = re.compile(r"^#\d+$")  # how quatanim names an unnamed glTF node, carried into other formats


def leaf(name: str) -> str:
    name = name.rstrip("/").rsplit("/", 1)[-1]
    return "" if _UNNAMED.match(name) else name


def trs(t, q_wxyz, s) -> np.ndarray:
    """(T, 4, 4) matrices T R S of (T, 3) translations, (T, 4) rotations (w first), (T, 3) scales."""
    t, q, s = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (t, q_wxyz, s))
    count = max(len(t), len(q), len(s))
    out = np.tile(np.eye(4), (count, 1, 1))
    out[:, :3, :3] = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix() * s[:, None, :]
    out[:, :3, 3] = t
    return out


def _segment(name: str, world: np.ndarray, parent_world: np.ndarray | None) -> str:
    """A joint's name; an unnamed one (whose siblings may be unnamed too) with its local offset at the first
    time, rounded, so that unnamed siblings stay apart."""
    name = leaf(name)
    if name:
        return name
    local = world[0] if parent_world is None else np.linalg.solve(parent_world[0], world[0])
    return "@" + " ".join(f"{v:.2f}" for v in np.round(local[:3, 3], 2) + 0.0)  # + 0.0: no "-0.00"


def _keyed(names: list[str], parents: list[int],
           worlds: list[np.ndarray]) -> dict[tuple[str, ...], np.ndarray | None]:
    keys: list[tuple[str, ...]] = []
    for index, (name, parent) in enumerate(zip(names, parents, strict=True)):
        segment = _segment(name, worlds[index], worlds[parent] if parent >= 0 else None)
        keys.append((*keys[parent], segment) if parent >= 0 else (segment,))
    out: dict[tuple[str, ...], np.ndarray | None] = {}
    for key, world in zip(keys, worlds, strict=True):
        out[key] = None if key in out else world  # None: two joints look alike, neither can be compared
    return out


def gltf_worlds(path, times, clip=None, moved_only=False) -> dict[tuple[str, ...], np.ndarray | None]:
    """World matrices of the nodes of the default scene at `times` seconds (LINEAR/STEP samplers of every
    clip, or of the clip at index `clip`): every node, or (`moved_only`) those animated and their ancestors."""
    from pygltflib import GLTF2

    doc = GLTF2().load(str(path))
    curves = gltf_channels(path, clip)
    at = np.asarray(times, dtype=np.float64)
    parent = {c: i for i, node in enumerate(doc.nodes) for c in (node.children or [])}
    order, stack = [], list(reversed(doc.scenes[doc.scene or 0].nodes))
    while stack:
        index = stack.pop()
        order.append(index)
        stack.extend(reversed(doc.nodes[index].children or []))
    worlds = {}
    for index in order:
        node = doc.nodes[index]
        if node.matrix is not None:
            local = np.broadcast_to(np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T, (at.size, 4, 4))
        else:
            parts = {"translation": node.translation or [0, 0, 0],
                     "rotation": [(node.rotation or [0, 0, 0, 1])[i] for i in (3, 0, 1, 2)],
                     "scale": node.scale or [1, 1, 1]}
            for path_name in parts:
                curve = curves.get((index, path_name))
                parts[path_name] = np.broadcast_to(parts[path_name], (at.size, 4 if path_name == "rotation" else 3)) \
                    if curve is None else gltf_evaluate(*curve, at, path_name == "rotation")
            local = trs(parts["translation"], parts["rotation"], parts["scale"])
        worlds[index] = local if index not in parent else worlds[parent[index]] @ local
    if moved_only:
        # The nodes the clip moves and their ancestors: the joints a hierarchy read from this file holds.
        keep: set[int] = set()
        for node in {n for n in (key[0] for key in curves) if isinstance(n, int)}:
            while node is not None and node not in keep:
                keep.add(node)
                node = parent.get(node)
        order = [n for n in order if n in keep]
    position = {node: i for i, node in enumerate(order)}
    return _keyed([doc.nodes[n].name or "" for n in order], [position.get(parent.get(n, -1), -1) for n in order],
                  [worlds[n] for n in order])


def usd_worlds(path, time_codes) -> dict[tuple[str, ...], np.ndarray]:
    """Skeleton-space joint matrices of the stage's one Skeleton at `time_codes`, by UsdSkel itself.

    Joints are named by the names quatanim stored in the SkelAnimation's customData where present
    (the file's own record of them), else by their joint paths' last elements.
    """
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    skeletons = [p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    assert len(skeletons) == 1, skeletons
    root = UsdSkel.Root(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Root)))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(skeletons[0]))
    joints = [str(j) for j in query.GetJointOrder()]
    names = list(joints)
    anim = query.GetAnimQuery().GetPrim()
    stored = anim.GetCustomData().get("quatanim:trackNames") if anim else None
    if stored is not None:
        by_path = dict(zip([str(j) for j in UsdSkel.Animation(anim).GetJointsAttr().Get()], stored, strict=True))
        names = [by_path.get(j, j) for j in joints]
    parents = list(query.GetTopology().GetParentIndices())
    per_time = np.stack([np.asarray(query.ComputeJointSkelTransforms(float(t)), dtype=np.float64).transpose(0, 2, 1)
                         for t in time_codes])
    return _keyed(names, parents, [per_time[:, j] for j in range(len(joints))])


def _bvh_hierarchy(header: str) -> tuple[list[str], list[int], list[list[float]], list[list[str]]]:
    """Names, parents, OFFSETs and CHANNELS of a HIERARCHY text (End Sites skipped)."""
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []
    site = False
    for words in (line.split() for line in header.splitlines()):
        if not words:
            continue
        if words[0] in ("ROOT", "JOINT"):
            names.append(" ".join(words[1:]).rstrip("{").strip())
            parents.append(stack[-1] if stack else -1)
        elif words[0] == "End":
            site = True
        elif words[0] == "{" and not site:
            stack.append(len(names) - 1)
        elif words[0] == "}":
            if site:
                site = False
            else:
                stack.pop()
        elif words[0] == "OFFSET" and not site:
            offsets.append([float(v) for v in words[1:4]])
        elif words[0] == "CHANNELS":
            channels.append(words[2:])
    return names, parents, offsets, channels


def bvh_worlds(path, frames=None) -> tuple[np.ndarray, dict[tuple[str, ...], np.ndarray | None]]:
    """Frame times (F,) and world matrices (F, 4, 4) per joint, by forward kinematics of the file's text.

    With `frames` (fractional frame numbers), the worlds there instead: each joint's local rotation
    slerped and its position lerped between the frames around (BVH itself defines only whole frames).
    """
    from scipy.spatial.transform import Slerp

    with open(path) as handle:
        header, motion = handle.read().split("MOTION", 1)
    names, parents, offsets, channels = _bvh_hierarchy(header)
    motion_lines = [line for line in motion.strip().splitlines() if line.strip()]
    frame_time = float(motion_lines[1].split(":")[1])
    values = np.array([[float(v) for v in line.split()] for line in motion_lines[2:]]).reshape(len(motion_lines) - 2, -1)
    count = values.shape[0]
    at = np.arange(count, dtype=np.float64) if frames is None else np.clip(np.asarray(frames, dtype=np.float64),
                                                                            0, count - 1)
    column, worlds = 0, []
    for index, joint_channels in enumerate(channels):
        position = np.broadcast_to(np.asarray(offsets[index]), (count, 3)).copy()
        order, angles = "", []
        for name in joint_channels:
            if name.endswith("position"):
                position[:, "XYZ".index(name[0])] = values[:, column]
            else:
                order += name[0]
                angles.append(values[:, column])
            column += 1
        rotation = Rotation.identity(count) if not order else Rotation.from_euler(order, np.column_stack(angles),
                                                                                  degrees=True)
        if count > 1:
            rotation = Slerp(np.arange(count), rotation)(at)
            position = np.column_stack([np.interp(at, np.arange(count), position[:, k]) for k in range(3)])
        local = np.tile(np.eye(4), (at.size, 1, 1))
        local[:, :3, :3] = rotation.as_matrix()
        local[:, :3, 3] = position
        worlds.append(local if parents[index] < 0 else worlds[parents[index]] @ local)
    return np.arange(count) * frame_time, _keyed(names, parents, worlds)
