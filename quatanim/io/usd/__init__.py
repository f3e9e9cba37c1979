"""USD (``.usd``, ``.usda``, ``.usdc``, ``.usdz``): xformOps and UsdSkel animations.

Reading
-------
The stage is composed by USD, so sublayer offsets and scales apply and every
time is a stage time. Reading and writing run in a child process
(:mod:`.isolation`): a crash inside USD becomes ``USD crashed while reading
this file`` (or writing). Before composition, a layer dependency that is not a
regular file (a FIFO, a device) is refused; after composition and before any
time-sample query, every layer the stage uses is checked for a
``timeCodesPerSecond`` or ``framesPerSecond`` that is not finite and > 0
(USD's time queries hang on them; :mod:`.stage`).

Tracks:

* **Transforms** (:mod:`.xformops`). Every ``UsdGeom.Xformable`` prim with
  time-sampled ``xformOp:orient`` (quatf, quatd, quath), ``rotateXYZ`` …
  ``rotateZYX``, ``rotateX|Y|Z``, ``translate``, ``scale``, or a rigid
  ``transform``. The unsuffixed ops of a prim form the track named by the prim
  path (``/World/arm``), ops with a suffix the track ``/World/arm:pivot``.
  A matrix op with scale or shear is left as it is, with a warning.
* **Skeletal animations** (:mod:`.skel`). Each joint of a ``UsdSkel.Animation``
  with time-sampled ``rotations``, ``translations`` and/or ``scales`` is a track
  named ``<animation prim path>[<joint path>]``.

An attribute whose value type is not the one its op or schema holds (an
``xformOp:orient`` of float3, say) is refused, naming it. So is a value block
(``None``) among time samples: quatanim cannot resample a blocked interval
and does not invent values for it.

The stage's ``timeCodesPerSecond`` becomes the animation's; an authored
``startTimeCode``/``endTimeCode`` becomes the default grid range (with a
warning when composed keys fall outside it) and an authored
``framesPerSecond`` the default grid rate. The stage's time metadata is kept
in ``animation.source["usd"]``, a :class:`~.records.StageSource`.

Writing
-------
See :mod:`.writing`: a flattened copy of the input stage with the resampled
samples (or, with ``override=True``, a layer of ``over`` opinions that
sublayers it), or a new stage for other inputs; ``.usdz`` is the flattened
copy packaged, byte-deterministic, its root layer named after the output.

pxr is imported only when a USD file is read or written.
"""

from __future__ import annotations

import numpy as np

from ...model import Animation, Track
from .diagnostics import QuatanimWarning, UsdWarning
from .reading import OutsideStageRangeWarning
from .records import OpSource, SkelSource, StageSource, XformSource
from . import writing

__all__ = [
    "SUFFIXES", "OpSource", "OutsideStageRangeWarning", "QuatanimWarning", "SkelSource", "StageSource",
    "UsdWarning", "XformSource", "dumps", "read", "resample", "resamples", "resolve", "stored", "write",
]

SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")


def read(path: str, isolate: bool = True) -> Animation:
    """Read every animated transform and skeletal animation of the USD stage at `path`.

    Parameters
    ----------
    path : str
    isolate : bool, default True
        Read in a child process, so that a crash inside USD raises
        :class:`~quatanim.errors.InvalidDataError` instead of killing this
        process (see :mod:`.isolation`).

    Returns
    -------
    Animation
        Picklable: provenance is kept by file path (``animation.source["usd"]``).
    """
    from .isolation import isolation_enabled, run_isolated
    from .reading import read_stage

    if isolate and isolation_enabled():
        return run_isolated(read_stage, (path,), path)
    return read_stage(path)


def write(animation: Animation, path: str, override: bool = False, frames_per_second: float | None = None, *,
          isolate: bool = True) -> None:
    """Write `animation` as USD at `path`; its suffix picks usda, usdc or usdz (see :mod:`.writing`).

    Parameters
    ----------
    animation : Animation
    path : str
        Usually the temporary path :func:`quatanim.io.save` renames afterwards.
    override : bool
        USD input only: write a layer of ``over`` opinions that sublayers the input.
    frames_per_second : float, optional
        The baked rate, authored as ``framesPerSecond``.
    isolate : bool, default True
        Write in a child process: the writer reopens the input stage, and builds
        prims from track names, either of which can crash USD (``USD crashed
        while writing this file``).
    """
    import os
    import tempfile

    from .isolation import isolation_enabled, run_isolated

    args = (animation, path, override, frames_per_second)
    if not (isolate and isolation_enabled()):
        writing.write(*args)
        return
    if os.path.splitext(path)[1].lower() != ".usdz":
        run_isolated(writing.write, args, writing.final_path(path), "writing")
        return
    # The packaging folder is ours, not the child's: a child killed by a signal cannot remove it.
    with tempfile.TemporaryDirectory(prefix="quatanim-usdz-") as scratch:
        run_isolated(writing.write, (*args, scratch), writing.final_path(path), "writing")


def _angle_curve(track: Track):
    """The track's :class:`.angles.AuthoredAngles` if its rotations are still that curve, else None."""
    from .angles import KEY, AuthoredAngles

    record = track.source.get(KEY)
    return record if isinstance(record, AuthoredAngles) and record.describes(track) else None


def resamples(animation: Animation) -> bool:
    """Whether `animation` needs :func:`resample` (a track of an Euler or single-axis rotate op), not
    :meth:`Animation.resample`: the pipeline then evaluates it whole instead of streaming it."""
    return any(_angle_curve(track) is not None for track in animation.tracks)


def resample(animation: Animation, step: float | None = None, fps: float | None = None,
             start: float | None = None, end: float | None = None, method: str | None = None,
             extrapolate: str = "hold", translation: str = "linear", times=None) -> Animation:
    """:meth:`Animation.resample` for a stage read from USD: rotate ops as USD evaluates them.

    A track of an Euler or single-axis rotate op (``rotateY``, ``rotateXYZ:tilt``...)
    gets, at each grid time, the rotation of the op's angles interpolated linearly
    in the op's precision (USD's value resolution, :mod:`.angles`), whatever
    `method` says, sign-continuous; its translations and scales are resampled as
    by :meth:`Animation.resample`. The sampled track keeps the angles at the grid
    (``source["usd_angles"]``), so a USD output authors them on the op: turns of
    more than half a turn between samples survive. Other tracks are resampled by
    :meth:`Animation.resample`. Same parameters.
    """
    from ... import interpolate
    from ...errors import InvalidDataError, Location
    from .angles import KEY

    grid = animation.grid(step, fps, start, end) if times is None else times
    out = animation.resample(times=grid, method=method, extrapolate=extrapolate, translation=translation)
    tracks = []
    for track, sampled in zip(animation.tracks, out.tracks, strict=True):
        curve = _angle_curve(track)
        if curve is not None:
            try:
                angles = curve.at(np.array(sampled.times), extrapolate)
            except interpolate.OutOfRangeError as exc:
                raise InvalidDataError(str(exc), Location(track=track.name)) from None
            sampled = sampled._trusted(sampled.times, angles.sampled_rotations(), sampled.translations,
                                       sampled.scales)
            sampled.source[KEY] = angles
        tracks.append(sampled)
    return out.replace_tracks(tracks)


def stored(animation: Animation, override: bool = False, frames_per_second: float | None = None) -> Animation:
    """`animation` as a written USD file holds it, read back in float64 (see :func:`.writing.stored`); no pxr."""
    return writing.stored(animation, override, frames_per_second)


def resolve(track: Track, times: np.ndarray) -> dict[str, np.ndarray]:
    """A track of :func:`stored` evaluated as pxr resolves it (see :func:`.resolution.resolve`); no pxr."""
    from .resolution import resolve as resolved

    if "usd_values" not in track.source:  # a matrix op's track, or one the writer does not write: float64
        return {c: getattr(track.sample(times, "slerp", "hold"), c) for c in ("rotations", "translations", "scales")
                if getattr(track, c) is not None}
    return resolved(track, times)


def dumps(animation: Animation, override: bool = False, frames_per_second: float | None = None, *,
          isolate: bool = True) -> bytes:
    """The stage as usda text (for ``-o -`` with ``--format usda``), in a child process like :func:`write`."""
    from .isolation import isolation_enabled, run_isolated

    args = (animation, override, frames_per_second)
    if isolate and isolation_enabled():
        return run_isolated(writing.dumps, args, "-", "writing")
    return writing.dumps(*args)
