"""glTF 2.0 (``.gltf`` text, ``.glb`` binary): node animation in and out.

Reading
-------
Every animation is a clip. Its node ``rotation``, ``translation`` and ``scale``
channels become tracks; ``weights`` (morph targets) and channels without a node
are kept untouched for the writer but not read. Samplers follow the glTF 2.0
specification: ``STEP``, ``LINEAR`` (slerp along the shorter arc for rotations)
and ``CUBICSPLINE`` (Hermite with in and out tangents times the key spacing,
rotations normalized after evaluation). Accessors may be float or normalized
(unsigned) byte or short, strided or sparse; buffers may be data URIs, external
files beside the asset, or the GLB binary chunk.

Track names
    A track is named after its node's path from the root of the node hierarchy:
    ``/Armature/Hips``. A ``/`` inside a node name becomes ``_``. A node without a
    name, or whose name repeats among its siblings, gets ``#<node index>`` appended
    to its segment: ``/Armature/#4``, ``/Armature/Bone#7``. Names do not depend on
    the order of the channels, so they stay stable when a file is re-exported.
    When the channels of one node have different key times, each becomes its own
    track, named ``<path>:rotation``, ``<path>:translation`` or ``<path>:scale``.

Time
    glTF keeps time in seconds: clips are read with ``time_codes_per_second = 1``
    and key times are the float32 values of the file, exactly (CesiumMan's first
    key is 0.041666668 s). ``source["frames_per_second"]`` is 30, gltfpack's rate,
    so :meth:`Animation.grid` steps 1/30 s by default. The default grid starts at
    the clip's first key exactly and ends at the last grid time at or before the
    clip's last key, so an off-grid last key is not sampled unless `end` is given.

Resampling
    quatanim's kernels do not include glTF's cubic, so the reader keeps every
    channel's values and tangents in ``Track.source["gltf"]`` and :func:`resample`
    (or :func:`sample_track`, which :meth:`Animation.resample` uses for these
    tracks too) evaluates each sampler as the specification does, whatever the
    method: the file defines the curve.

    - A track whose rotation sampler is ``STEP`` has ``source["interpolation"] =
      "step"``, as a JSON track can: its default method (and JSON output says so).
      What is resampled from a ``STEP`` sampler is written ``STEP`` again (the
      held samples are a step curve on the new grid; ``source["gltf_step"]``).
    - ``CUBICSPLINE`` channels are baked: the spec's cubic, exact at every grid
      time, written ``LINEAR`` in between, with a :class:`CubicSplineBakedWarning`
      from :func:`resample` and :func:`resample_clips` naming them. quatanim has no
      resampling method that keeps glTF's Hermite curve with its authored tangents;
      a channel that must stay as authored is left out of the resampling
      (``--track``), and ``quatanim reduce --method cubicspline`` writes
      CUBICSPLINE with tangents of its own.

Writing
-------
A clip read from glTF is written back into its own asset: only the resampled
channels' samplers and accessors change (see :mod:`._write`). Any other animation
creates a file with one node per track, arranged as ``source["hierarchy"]`` says
when it is present. A track's ``source["gltf_interpolation"]`` (:class:`ChannelInterpolations`,
set by ``reduce`` on step curves and on tracks kept as authored) fixes its channels'
interpolation whatever the writer's option. Rotations are stored unit and sign-continuous; input accessors
get ``min`` and ``max``; the output is deterministic, byte for byte.

The document model is the JSON tree itself (orjson), not pygltflib, whose round
trip drops properties it has no field for and adds default values.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from ...model import Animation
from ._evaluate import CubicSplineBakedWarning, cubic_spline, resample, resample_clips, sample_track
from ._read import (DEFAULT_FPS, ChannelInterpolations, GltfChannel, GltfSource, GltfTrack, StepCurves, read,
                    read_clips)
from ._write import INTERPOLATION_OPTIONS, Interpolation, channel_interpolations, check, encode, stored

__all__ = [
    "DEFAULT_FPS", "INTERPOLATION_OPTIONS", "SUFFIXES", "ChannelInterpolations", "CubicSplineBakedWarning",
    "GltfChannel", "GltfSource", "GltfTrack", "Interpolation", "StepCurves", "channel_interpolations",
    "check_writable", "cubic_spline", "dumps",
    "read", "read_clips", "referenced_files", "resample", "resample_clips", "sample_track", "stored", "write",
]

SUFFIXES = (".gltf", ".glb")


def referenced_files(path: str) -> list[str]:
    """The files beside `path` that it uses: its external buffers and images (``data:`` URIs aside).

    References the reader would refuse (a scheme, a path outside the asset's folder) are left out: reading
    the file reports them. An unreadable `path` uses none.
    """
    from ...errors import InvalidDataError
    from ._document import load, resolve_uri

    try:
        document = load(path)
    except InvalidDataError:
        return []
    files = []
    for kind in ("buffers", "images"):
        for index, spec in enumerate(document.items(kind)):
            uri = spec.get("uri") if isinstance(spec, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:"):
                try:
                    files.append(resolve_uri(path, uri, f"{kind}[{index}].uri"))
                except InvalidDataError:
                    continue
    return files


def _as_list(animations: Animation | Sequence[Animation]) -> list[Animation]:
    return [animations] if isinstance(animations, Animation) else list(animations)


def write(animations: Animation | Sequence[Animation], path: str, interpolation: Interpolation = "LINEAR") -> None:
    """Write one clip or a list of clips to `path` (``.glb`` binary, otherwise ``.gltf`` text).

    Parameters
    ----------
    animations : Animation or sequence of Animation
        Clips read from one glTF file are written back into it; others create new nodes.
    path : str
    interpolation : {'LINEAR', 'STEP', 'CUBICSPLINE'} or mapping
        Of the samplers written: one for every channel, or a mapping from glTF channel path
        (``'rotation'``, ``'translation'``, ``'scale'``) to one, the paths it leaves out ``LINEAR``
        (``reduce(method='step')`` is written ``{'rotation': 'STEP'}``: its translations are linear).
        ``STEP`` is for ``step`` resampling; other methods are baked as ``LINEAR``, except that a
        channel resampled from a STEP sampler stays ``STEP`` (see :func:`channel_interpolations`).
        ``CUBICSPLINE`` takes each track's tangents from ``reduce(..., method='cubicspline')``
        (``source["cubicspline"]``), else from its own keys (see :func:`quatanim.hermitesearch.keys_of`);
        a one-key channel is written ``LINEAR``.
    """
    binary = path.lower().endswith(".glb")
    data = encode(_as_list(animations), binary, os.path.dirname(os.path.abspath(path)), interpolation)
    with open(path, "wb") as handle:
        handle.write(data)


def check_writable(animations: Animation | Sequence[Animation], path: str,
                   interpolation: Interpolation = "LINEAR") -> None:
    """Refuse, before any work, what :func:`write` would refuse without reading the source asset.

    Raises
    ------
    InvalidDataError
        An unknown `interpolation`.
    OutputError
        No animation, clips of different files, or a source asset gone or changed since it was read.
    """
    check(_as_list(animations), interpolation)


def dumps(animations: Animation | Sequence[Animation], interpolation: Interpolation = "LINEAR") -> bytes:
    """The ``.gltf`` text of `animations` (buffers embedded as data URIs)."""
    return encode(_as_list(animations), False, os.getcwd(), interpolation)



