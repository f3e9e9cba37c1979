"""USD's curve of an Euler or single-axis rotate op: its angles interpolated linearly, then composed.

``UsdAttribute::Get(t)`` interpolates an op's *values* between time samples:
for ``xformOp:rotateY`` that is the angle, for ``rotateXYZ`` the three angles,
each linearly (``GfLerp`` in the value's own scalar type), and only then does
``UsdGeomXformOp`` turn them into a rotation. So ``rotateY {0: 0, 100: 360}``
is one full turn, ``{0: 0, 100: 270}`` turns +270 degrees (not -90 the short
way), and ``rotateXYZ (0,0,0) -> (30,40,50)`` is not the slerp of its end keys.

The reader keeps each such track's angles in ``track.source["usd_angles"]``
(an :class:`AuthoredAngles`), and :func:`quatanim.io.usd.resample` evaluates
that curve at each grid time, as glTF's ``CUBICSPLINE`` is evaluated by the
glTF adapter: whatever `method` says, the file defines the curve. A record
applies only while its times are the track's (a track resampled or edited by
other code no longer has that curve).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ... import interpolate, quat
from .records import OpSource
from .resolution import gf_lerp
from .vt import numpy_dtype

__all__ = ["KEY", "AuthoredAngles", "authored_angles"]

Array = NDArray[np.float64]

#: The key of the record in ``track.source``.
KEY = "usd_angles"


@dataclass(frozen=True, eq=False)
class AuthoredAngles:
    """An Euler or single-axis op's angles at a track's keys, as USD resolves them: plain, picklable.

    Attributes
    ----------
    op : OpSource
        The rotate op (``kind`` ``'euler'`` or ``'axis'``).
    times : ndarray, shape (N,)
        The track's key times.
    values : ndarray, shape (N, 3) or (N,)
        Degrees, float64 copies of the op's values: ``(x, y, z)`` for an Euler op
        (whatever its order), the angle for a single-axis op.
    """

    op: OpSource
    times: Array
    values: Array

    def describes(self, track) -> bool:
        """Whether the record still holds `track`'s keys (not those of a resampled or edited copy)."""
        return np.array_equal(self.times, np.asarray(track.times))

    def is_slerp_of_its_keys(self) -> bool:
        """Whether slerp between the keys is USD's curve: a single-axis op whose every step is under half a turn.

        Turning about one axis at a constant rate is the slerp of the two ends when they are less than half a
        turn apart; an Euler op's lerped angles are not (nor is a longer step, which slerp takes the short way).
        """
        steps = np.abs(np.diff(self.values))
        return self.op.kind == "axis" and bool(np.all(steps < 180.0))

    @property
    def label(self) -> str:
        """E.g. ``'USD xformOp:rotateY angles, interpolated linearly'``."""
        return f"USD {self.op.attr} angles, interpolated linearly"

    def rotations(self, values: Array | None = None) -> Array:
        """Quaternions (N, 4), w first, of `values` (default: the record's), as the reader reads the op."""
        from .xformops import rotations_of

        return rotations_of(self.op, self.values if values is None else values)

    def at(self, grid: Array, extrapolate: str = "hold") -> AuthoredAngles:
        """USD's angles at `grid` (strictly increasing), in the op's own precision (GfLerp), as a new record.

        Outside the keys the end keys hold (USD's own rule); ``'cycle'`` repeats the
        keys' span, each repetition offset by the whole turns nearest to the span's
        own change (per axis), so that the angles written at the grid turn on across
        each wrap as the rotation does, and those inside the span are USD's own;
        ``'error'`` raises :class:`~quatanim.interpolate.OutOfRangeError` as
        :func:`~quatanim.interpolate.locate` does. `grid` is copied, not kept.
        """
        grid = np.array(grid, dtype=np.float64)
        lookup = interpolate.locate(self.times, grid, extrapolate)
        upper = np.minimum(lookup.segment + 1, self.times.shape[0] - 1)
        u = lookup.u if self.values.ndim == 1 else lookup.u[:, None]
        dtype = numpy_dtype(self.op.type_name)
        values = gf_lerp(self.values[lookup.segment], self.values[upper], u, dtype)
        if extrapolate == "cycle" and self.times.shape[0] > 1:
            values = values + self._repetitions(grid) * self._turns_per_repetition()
        for array in (grid, values):
            array.flags.writeable = False
        return AuthoredAngles(self.op, grid, values)

    def _repetitions(self, grid: Array) -> Array:
        """Which repetition of the keys' span each grid time falls in (0 inside it), as ``locate`` wraps it."""
        first, last = float(self.times[0]), float(self.times[-1])
        with np.errstate(over="ignore", invalid="ignore"):  # folded inside the range: 0 repetitions
            counts = np.round((grid - interpolate.fold_into_range(grid, first, last)) / (last - first))
        return counts if self.values.ndim == 1 else counts[:, None]

    def _turns_per_repetition(self) -> Array:
        """The whole turns (degrees, per axis) nearest to the change over the keys' span."""
        return 360.0 * np.round((self.values[-1] - self.values[0]) / 360.0)

    def sampled_rotations(self) -> Array:
        """:meth:`rotations`, sign-continuous: the stream a resampled track holds."""
        return quat.make_continuous(self.rotations())


def authored_angles(source: OpSource, times: list[float], values: Array) -> AuthoredAngles:
    """The record of a rotate op's float64 values at the track's `times` (copies, read-only)."""
    record = AuthoredAngles(source, np.array(times, dtype=np.float64), np.array(values, dtype=np.float64))
    record.times.flags.writeable = False
    record.values.flags.writeable = False
    return record
