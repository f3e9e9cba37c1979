"""A resampled animation evaluated lazily, block by block, for writers that stream.

:meth:`Animation.resample` holds every output sample in memory at once: about
110 bytes per sample and track, before serialization doubles it.
:class:`ResampledAnimation` holds only the keys and the shared grid, and hands
a streaming writer one block of rows at a time, so peak memory depends on the
keys and the block size, not on the number of samples.

Each block is computed by the same code as a full resample
(:meth:`Track._sample_on` on a slice of the shared grid, so every method and
extrapolation mode works unchanged), and the rotation stream stays
sign-continuous across block boundaries. The blocks, concatenated, equal
``animation.resample(times=grid, ...)`` bit for bit.
"""

from __future__ import annotations

import copy
from typing import Any
from collections.abc import Iterator, Mapping

import numpy as np
from numpy.typing import NDArray

from .errors import InvalidDataError, Location
from .model import Animation, Track, _sample_times, record_method

__all__ = ["BLOCK", "BLOCK_PER_KEY", "ResampledAnimation", "ResampledTrack"]

Array = NDArray[np.float64]

#: Rows per block, at least: large enough that per-block overhead vanishes (a multiple of the
#: kernels' own cache block), small enough that a block of every channel stays a few MB.
BLOCK = 65536
#: Rows per block per key, at least. Every block prepares the kernels' per-key tables again
#: (O(keys): SQUAD's controls cost about 2.3 samples' work per key), so a track with very many
#: keys gets proportionally larger blocks: the repeated preparation then costs at most about
#: half the evaluation (SQUAD; slerp about a quarter), and memory still follows the keys, not the samples.
BLOCK_PER_KEY = 4

_CHANNELS = ("rotations", "translations", "scales")


def _only(track: Track, channel: str) -> Track:
    """`track` with every animated channel but `channel` removed (shares the arrays)."""
    part = copy.copy(track)
    for other in _CHANNELS:
        if other != channel:
            setattr(part, other, None)
    return part


class ResampledTrack:
    """One track of a :class:`ResampledAnimation`: its name, metadata and channels, evaluated on demand.

    Attributes
    ----------
    name : str
    metadata, source : dict
        As on the source :class:`~quatanim.model.Track`.
    channels : tuple of str
        The channels the track has, of ``'rotations'``, ``'translations'`` and
        ``'scales'`` (their arrays come from :meth:`blocks`).
    """

    def __init__(self, track: Track, grid: Array, settings: tuple[str, str, str], block: int):
        self._track = track
        self._grid = grid
        self._settings = settings
        self._block = block
        self.name = track.name
        self.metadata = dict(track.metadata)
        self.source = dict(track.source)
        record_method(self.source, settings[0])
        self.channels = tuple(c for c in _CHANNELS if getattr(track, c) is not None)
        self._cache: dict[tuple[str, int, int], Array] = {}

    def __len__(self) -> int:
        return self._grid.shape[0]

    def __repr__(self) -> str:
        return f"ResampledTrack({self.name!r}, {len(self)} samples, {'+'.join(self.channels)}, lazy)"

    def _evaluate(self, channel: str, low: int, high: int) -> Array:
        cached = self._cache.pop((channel, low, high), None)
        if cached is not None:
            return cached
        method, extrapolate, translation = self._settings
        sampled = _only(self._track, channel)._sample_on(self._grid[low:high], method, extrapolate, translation)
        return getattr(sampled, channel)

    def check(self) -> None:
        """Evaluate the first and last blocks, so that a refusal (``extrapolate='error'``) comes first.

        The grid is sorted, so its earliest and latest times lie in those blocks.
        The first block is kept for :meth:`blocks`, so a one-block track is evaluated once.
        """
        count = len(self)
        channel = self.channels[0]
        first = (channel, 0, min(self._block, count))
        self._cache[first] = self._evaluate(*first)
        if count > self._block:
            self._evaluate(channel, count - self._block, count)

    def blocks(self, field: str) -> Iterator[Array]:
        """Consecutive blocks of `field` (``'times'`` or a channel): arrays of rows ``[lo, hi)``.

        Rotation blocks continue the sign of the previous block's last sample, so
        the concatenated stream is sign-continuous as a whole.
        """
        count = len(self)
        if field == "times":
            for low in range(0, count, self._block):
                yield self._grid[low:low + self._block]
            return
        if field not in self.channels:
            raise KeyError(field)
        previous: Array | None = None
        for low in range(0, count, self._block):
            values = self._evaluate(field, low, min(low + self._block, count))
            if field == "rotations":
                if previous is not None and values.shape[0] and np.dot(values[0], previous) < 0:
                    values = -values
                previous = values[-1] if values.shape[0] else previous
            yield values

    def materialize(self) -> Track:
        """The whole resampled :class:`~quatanim.model.Track`, in memory."""
        method, extrapolate, translation = self._settings
        return self._track._sample_on(self._grid, method, extrapolate, translation)


class ResampledAnimation:
    """An animation resampled on one grid, evaluated block by block when written.

    Parameters
    ----------
    animation : Animation
        The keys.
    grid : ndarray, shape (M,)
        Validated, read-only, strictly increasing sample times (see :meth:`Animation.grid`).
    method, extrapolate, translation : str
        As for :meth:`Animation.resample`.
    block : int, default BLOCK
        Rows per block, at least.
    block_per_key : int, default BLOCK_PER_KEY
        Rows per block per key of a track, at least (see :data:`BLOCK_PER_KEY`).

    Raises
    ------
    InvalidDataError
        If a track cannot be sampled on this grid (such as ``extrapolate='error'``
        with times outside its keys), raised here, before any output exists.

    Notes
    -----
    Writers that stream take ``tracks`` and call :meth:`ResampledTrack.blocks`;
    any other consumer calls :meth:`materialize` for a plain :class:`Animation`.
    """

    def __init__(
        self, animation: Animation, grid: Array, method: str | None = None, extrapolate: str = "hold",
        translation: str = "linear", block: int = BLOCK, block_per_key: int = BLOCK_PER_KEY,
    ):
        if not isinstance(block, int) or block < 1:
            raise ValueError(f"Expected `block` to be a positive integer, got {block!r}.")
        if not isinstance(block_per_key, int) or block_per_key < 0:
            raise ValueError(f"Expected `block_per_key` to be a non-negative integer, got {block_per_key!r}.")
        if not isinstance(grid, np.ndarray) or grid.flags.writeable:
            # Validated and frozen once for all tracks, as Animation.resample does.
            grid = _sample_times(grid, animation.tracks[0].name if animation.tracks else None)
        self.time_codes_per_second = animation.time_codes_per_second
        self.metadata: dict[str, Any] = dict(animation.metadata)
        self.source: Mapping[str, Any] = dict(animation.source)
        self.grid = grid
        self.tracks = tuple(ResampledTrack(t, grid, (t.method_or_own(method), extrapolate, translation),
                                           max(block, block_per_key * len(t))) for t in animation.tracks)
        self._animation = animation
        for track in self.tracks:
            try:
                track.check()
            except InvalidDataError as exc:
                raise exc.at(track=track.name) from None

    def __len__(self) -> int:
        return len(self.tracks)

    def __repr__(self) -> str:
        return f"ResampledAnimation({len(self.tracks)} tracks, {self.grid.shape[0]} samples, lazy)"

    def materialize(self) -> Animation:
        """The resampled :class:`Animation`, every sample in memory."""
        return self._animation.replace_tracks(t.materialize() for t in self.tracks)


def nonfinite_error(values: Array, offset: int, track: str, field: str) -> InvalidDataError | None:
    """An error naming the first non-finite row of a block starting at sample `offset`, or None."""
    finite = np.isfinite(values)
    if finite.all():
        return None
    rows = finite.reshape(finite.shape[0], -1).all(axis=1)
    key = offset + int(np.flatnonzero(~rows)[0])
    return InvalidDataError(
        f"resampling gave a non-finite value at sample {key}; refusing to write it",
        Location(track=track, field=field),
    )
