"""Figures of resampled rotation curves (``quatanim plot``); needs the ``plot`` extra (matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from . import quat
from .errors import QuatanimError
from .model import Animation

__all__ = ["plot"]

_MAX_TRACKS = 6
_LINESTYLES = ("-", "--", ":", "-.")


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise QuatanimError("plotting needs matplotlib: pip install 'quatanim[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot(animation: Animation, path: str, methods: Sequence[str] = ("slerp",), grid: np.ndarray | None = None,
         width: int = 1400, height: int = 900, dpi: int = 100) -> None:
    """Draw each rotation track's quaternion components and angular speed over time.

    One column per track (at most six), with one line style per method so
    that methods can be compared on one figure; the keys are marked. Angular
    speed is in degrees per second. The image format follows `path`'s suffix
    (png, svg, pdf).
    """
    plt = _pyplot()
    tracks = [t for t in animation.tracks if t.rotations is not None][:_MAX_TRACKS]
    if not tracks:
        raise QuatanimError("no track with rotations to plot")
    if grid is None:
        grid = animation.grid(step=min(1.0, _fine_step(animation)))
    tcps = animation.time_codes_per_second
    fig, axes = plt.subplots(2, len(tracks), figsize=(width / dpi, height / dpi), dpi=dpi, squeeze=False,
                             sharex="col")
    for column, track in enumerate(tracks):
        top, bottom = axes[0, column], axes[1, column]
        for number, method in enumerate(methods):
            curve = track.sample(grid, method=method).rotations
            style = _LINESTYLES[number % len(_LINESTYLES)]
            for c, label in enumerate("wxyz"):
                top.plot(grid, curve[:, c], style, color=f"C{c}", label=f"{label} ({method})" if column == 0 else None)
            speed = np.degrees(quat.angle(curve[:-1], curve[1:])) / np.diff(grid) * tcps
            bottom.plot(0.5 * (grid[1:] + grid[:-1]), speed, style, color="C4", label=method)
        keys = quat.make_continuous(track.rotations)
        for c in range(4):
            top.plot(track.times, keys[:, c], "o", color=f"C{c}", markersize=4)
        for t in track.times:
            bottom.axvline(t, color="0.85", linewidth=0.8, zorder=0)
        top.set_title(track.name if len(track.name) < 40 else "..." + track.name[-37:], fontsize=10)
        bottom.set_xlabel("time code")
    axes[0, 0].set_ylabel("quaternion component (dots: keys)")
    axes[1, 0].set_ylabel("angular speed (degrees / s)")
    axes[0, 0].legend(fontsize=8, ncol=len(methods), loc="best")
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"{', '.join(methods)} on {len(tracks)} track(s)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _fine_step(animation: Animation) -> float:
    """A step that puts at least ~400 samples over the key range, for smooth curves."""
    first = min(t.times[0] for t in animation.tracks)
    last = max(t.times[-1] for t in animation.tracks)
    return max((last - first) / 400.0, 1e-6) if last > first else 1.0
