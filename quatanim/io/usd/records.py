"""The reader-to-writer contract: plain, frozen, picklable records of where data came from.

An :class:`~quatanim.model.Animation` read from USD carries

* ``animation.source["format"] == "usd"``;
* ``animation.source["usd"]``: a :class:`StageSource` (the file, by path, and
  its time metadata; the writer reopens the stage from it);
* ``animation.source["time_range"]`` and ``["frames_per_second"]`` when the
  root layer authors them (the grid defaults, see :meth:`Animation.grid`);

and each of its tracks ``track.source["usd"]``: an :class:`XformSource` or a
:class:`SkelSource`. No live USD object is kept, so the animation pickles.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["OpSource", "SkelSource", "StageSource", "XformSource"]


@dataclass(frozen=True)
class StageSource:
    """The USD file an animation was read from, and the stage's time metadata.

    Attributes
    ----------
    path : str
        Absolute path of the file given to the reader (a ``.usdz`` stays the package).
    identifier : str
        The root layer's identifier.
    mtime_ns, size : int
        The file's modification time and size when read: the writer refuses to
        reopen a file that changed in between.
    time_codes_per_second : float
        The stage's (24 when unauthored).
    frames_per_second : float or None
        The root layer's ``framesPerSecond`` when authored.
    start_time_code, end_time_code : float or None
        The root layer's ``startTimeCode`` / ``endTimeCode`` when authored.
    """

    path: str
    identifier: str
    mtime_ns: int
    size: int
    time_codes_per_second: float
    frames_per_second: float | None = None
    start_time_code: float | None = None
    end_time_code: float | None = None


@dataclass(frozen=True)
class OpSource:
    """One animated attribute a track was read from.

    Attributes
    ----------
    attr : str
        Property name, e.g. ``xformOp:orient`` or ``xformOp:rotateXYZ:pivot``.
    type_name : str
        USD value type, e.g. ``quatf`` or ``double3``: the writer keeps it.
    kind : {'orient', 'euler', 'axis', 'translate', 'scale', 'transform'}
    sequence : str
        For ``euler``: the op's order in lower case (``'xyz'`` for rotateXYZ).
    axis : int
        For ``axis``: 0, 1 or 2 for rotateX, rotateY, rotateZ.
    """

    attr: str
    type_name: str
    kind: str
    sequence: str = ""
    axis: int = -1


@dataclass(frozen=True)
class XformSource:
    """A track read from the xformOps of one prim (one op suffix).

    ``transform`` is set for a rigid matrix op, and then the other ops are not.
    """

    prim: str
    rotation: OpSource | None = None
    translation: OpSource | None = None
    scale: OpSource | None = None
    transform: OpSource | None = None


@dataclass(frozen=True)
class SkelSource:
    """A track read from one joint of a ``UsdSkel.Animation``.

    Attributes
    ----------
    prim : str
        The SkelAnimation prim's path.
    joint : str
        The joint's path token, e.g. ``hip/knee``.
    joint_index, joint_count : int
        Its index in the animation's ``joints`` and their number.
    types : tuple of (str, str)
        ``(channel, USD type)`` for each animated channel, e.g. ``("rotations", "quatf[]")``.
    """

    prim: str
    joint: str
    joint_index: int
    joint_count: int
    types: tuple[tuple[str, str], ...]
