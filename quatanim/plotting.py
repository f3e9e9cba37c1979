"""Figures of resampled animation curves (``quatanim plot``); needs the ``plot`` extra (matplotlib).

One column per track, one row per kind of curve: quaternion components,
angular speed, translations, scales (the rows no drawn track has are left
out). Keys are marked; each method drawn has its own line style, so methods
can be compared on one figure.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import quat, timegrid
from .errors import QuatanimError
from .model import Animation, Track

__all__ = ["CLIP_PERCENTILE", "MATPLOTLIB_HINT", "MAX_TRACKS", "choose_tracks", "figure", "plot", "speed_limit"]

#: At most this many tracks (columns) are drawn on one figure.
MAX_TRACKS = 6
#: The angular-speed axis ends a little above this percentile of the drawn speeds when the
#: fastest sample is far above it (one step-method jump would flatten every other curve).
CLIP_PERCENTILE = 98.0
#: Clip only when the fastest sample exceeds the percentile by this factor.
_CLIP_FACTOR = 3.0
_HEADROOM = 1.25
#: How to get matplotlib, from PyPI or from a clone of the repository.
MATPLOTLIB_HINT = "plotting needs matplotlib: pip install \"quatanim[plot]\" (from a clone: pip install \".[plot]\")"

_LINESTYLES = ("-", "--", ":", "-.")
_SPEED_COLOURS = ("C4", "C5", "C8", "C9")  # not the component colours C0-C3
_ROWS = {
    "rotations": "quaternion w, x, y, z\n(dots: keys)",
    "speed": "angular speed (degrees / s)",
    "translations": "translation x, y, z\n(dots: keys)",
    "scales": "scale x, y, z\n(dots: keys)",
}


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise QuatanimError(MATPLOTLIB_HINT) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _is_static(track: Track) -> bool:
    return all(values is None or bool(np.all(values == values[0]))
               for values in (track.rotations, track.translations, track.scales))


def choose_tracks(tracks: Sequence[Track], limit: int = MAX_TRACKS) -> tuple[list[Track], list[Track]]:
    """The tracks to draw and the ones left out, each in file order.

    Animated tracks come before static ones (a track holding one pose draws
    flat lines), so that the columns show what moves.
    """
    ranked = sorted(range(len(tracks)), key=lambda i: (_is_static(tracks[i]), i))
    keep = set(ranked[:limit])
    return ([t for i, t in enumerate(tracks) if i in keep], [t for i, t in enumerate(tracks) if i not in keep])


def _fine_grid(animation: Animation) -> np.ndarray:
    """Over every key and the file's own range, at least ~400 samples (one per time code at most)."""
    first, last = timegrid.key_range(np.asarray(t.times) for t in animation.tracks)
    if animation.source.get("time_range") is not None:
        start, end = animation.source["time_range"]
        if start <= end:  # a swapped range is the file's problem; the keys still draw
            first, last = min(first, float(start)), max(last, float(end))
    step = min(1.0, (last - first) / 400.0) if last > first else 1.0
    return timegrid.make_grid(first, last, max(step, 1e-6))


def speed_limit(speeds: Sequence[np.ndarray], reference: Sequence[np.ndarray] | None = None) -> float | None:
    """Top of the angular-speed axis, or None to show every sample.

    Parameters
    ----------
    speeds : sequence of ndarray, each shape (M,)
        The speeds drawn in one panel (all methods).
    reference : sequence of ndarray, optional
        The speeds that set the scale (default: `speeds`). The plot passes
        those of the continuous methods: a step method's jumps are impulses
        whose height is the jump over one sample step, not a speed of the motion.

    Returns
    -------
    float or None
        ``1.25 * P``, where ``P`` is the :data:`CLIP_PERCENTILE` percentile of
        the `reference` samples, when the fastest of `speeds` is more than
        ``3 * P``; else None.
    """
    def finite(arrays: Sequence[np.ndarray]) -> np.ndarray:
        values = np.concatenate([np.ravel(a) for a in arrays]) if arrays else np.empty(0)
        return values[np.isfinite(values)]

    values, scale = finite(speeds), finite(speeds if reference is None else reference)
    if values.size == 0 or scale.size == 0:
        return None
    robust = float(np.percentile(scale, CLIP_PERCENTILE))
    if robust > 0 and values.max() > _CLIP_FACTOR * robust:
        return _HEADROOM * robust
    return None


def _angular_speed(grid: np.ndarray, curve: np.ndarray, tcps: float) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint times and degrees per second between consecutive samples."""
    speed = np.degrees(quat.angle(curve[:-1], curve[1:])) / np.diff(grid) * tcps
    return 0.5 * (grid[1:] + grid[:-1]), speed


def _short(name: str, width: int = 40) -> str:
    return name if len(name) <= width else "..." + name[-(width - 3):]


def _common_prefix(names: Sequence[str]) -> str:
    """The longest shared prefix ending in '/', for prim paths such as /Root/Geom/a and /Root/Geom/b."""
    if len(names) < 2:
        return names[0][: names[0].rfind("/") + 1] if names and names[0].count("/") > 1 else ""
    prefix = os.path.commonprefix(list(names))  # noqa: RUF071 - by character, then cut back to a '/'
    return prefix[: prefix.rfind("/") + 1] if prefix.count("/") > 1 else ""


class _Panels:
    """Draws one track's column of panels."""

    def __init__(self, grid: np.ndarray, methods: Sequence[str], tcps: float, translation: str):
        self.grid, self.methods, self.tcps, self.translation = grid, methods, tcps, translation
        self.sampled: dict[str, Track] = {}

    def sample(self, track: Track) -> None:
        self.sampled = {m: track.sample(self.grid, method=m, translation=self.translation) for m in self.methods}

    def components(self, ax, track: Track, channel: str, labels: str) -> None:
        for number, method in enumerate(self.methods):
            curve = getattr(self.sampled[method], channel)
            style = _LINESTYLES[number % len(_LINESTYLES)]
            for c, label in enumerate(labels):
                named = f"{label} ({method})" if channel == "rotations" else label
                ax.plot(self.grid, curve[:, c], style, color=f"C{c}", label=named)
            if channel != "rotations":
                break  # translations and scales do not depend on the rotation method
        keys = getattr(track, channel)
        if channel == "rotations":
            keys = quat.make_continuous(keys)
        for c in range(len(labels)):
            ax.plot(track.times, keys[:, c], "o", color=f"C{c}", markersize=4)

    def speed(self, ax, track: Track) -> None:
        curves = [_angular_speed(self.grid, np.asarray(self.sampled[m].rotations), self.tcps) for m in self.methods]
        for number, (method, (mid, speed)) in enumerate(zip(self.methods, curves, strict=True)):
            # Step's jumps are dense impulses: drawn faint and below, they do not hide the other methods.
            faint = {"alpha": 0.45, "linewidth": 0.9} if method == "step" else {}
            ax.plot(mid, speed, _LINESTYLES[number % len(_LINESTYLES)], color=_SPEED_COLOURS[number % 4], label=method,
                    zorder=2.5 - 0.1 * number - (1 if method == "step" else 0), **faint)
        for t in np.asarray(track.times):
            ax.axvline(t, color="0.85", linewidth=0.8, zorder=0)
        continuous = [s for m, (_, s) in zip(self.methods, curves, strict=True) if m != "step"]
        if not any(np.any(s > 0) for _, s in curves):
            ax.set_ylim(0, 1)
            ax.text(0.5, 0.5, "no rotation: one pose throughout", transform=ax.transAxes, ha="center",
                    va="center", color="0.5")
            return
        top = speed_limit([s for _, s in curves], continuous or None)
        if top is None:
            ax.set_ylim(bottom=0)
            return
        ax.set_ylim(0, top)
        clipped = [(mid[s > top], s[s > top]) for mid, s in curves]
        times = np.concatenate([m for m, _ in clipped])
        fastest = max(float(s.max()) for _, s in clipped if s.size)
        ax.plot(times, np.full(times.shape, 0.97 * top), "^", color="C3", markersize=6, clip_on=False,
                label="clipped")
        ax.text(0.99, 0.90, f"{times.size} clipped\nmax {fastest:.3g} deg/s", transform=ax.transAxes,
                ha="right", va="top", fontsize=7, color="C3",
                bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none", "pad": 1})


def _rows(tracks: Sequence[Track]) -> list[str]:
    rows = []
    if any(t.rotations is not None for t in tracks):
        rows += ["rotations", "speed"]
    rows += [c for c in ("translations", "scales") if any(getattr(t, c) is not None for t in tracks)]
    return rows


def _draw_cell(panels: _Panels, ax, track: Track, row: str) -> None:
    channel = "rotations" if row == "speed" else row
    if getattr(track, channel) is None:
        ax.text(0.5, 0.5, f"no {channel}", transform=ax.transAxes, ha="center", va="center", color="0.5")
        ax.set_yticks([])
        return
    if row == "speed":
        panels.speed(ax, track)
    else:
        panels.components(ax, track, channel, "wxyz" if channel == "rotations" else "xyz")


def _legends(axes, rows: list[str]) -> None:
    """One legend per row, on the row's first panel that has curves, naming each curve once."""
    for r in range(len(rows)):
        handles: dict[str, Any] = {}
        for ax in axes[r]:
            for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
                handles.setdefault(name, handle)
        home = next((ax for ax in axes[r] if ax.get_legend_handles_labels()[0]), None)
        if home is not None:
            home.legend(list(handles.values()), list(handles), fontsize=7, ncol=2 if len(handles) > 4 else 1,
                        loc="best")


def figure(animation: Animation, methods: Sequence[str] = ("slerp",), grid: np.ndarray | None = None,
           width: int = 1400, height: int = 900, dpi: int = 100, title: str | None = None,
           translation: str = "linear", hint: str | None = None) -> Any:
    """A matplotlib Figure of `animation`'s curves (see the module docstring).

    Parameters
    ----------
    animation : Animation
        At most :data:`MAX_TRACKS` of its tracks are drawn (:func:`choose_tracks`);
        the others are named at the foot of the figure, followed by `hint`.
    methods : sequence of str
        Rotation methods to draw, one line style each.
    grid : ndarray, shape (M,), optional
        Sample times; default: the file's range with at least ~400 samples.
    width, height, dpi : int
        Figure size in pixels, and its resolution.
    title : str, optional
        Usually the file name; heads the figure.
    translation : {'linear', 'cubic'}
        Translation and scale interpolation.
    hint : str, optional
        How to choose other tracks, shown after the names of those left out.

    The top axis of each column reads in seconds, the bottom one in time
    codes. The angular-speed axis is clipped (see :func:`speed_limit`) and the
    clipped samples are marked with red triangles at its top.
    """
    plt = _pyplot()
    if not animation.tracks:
        raise QuatanimError("no track to plot")
    shown, left_out = choose_tracks(animation.tracks)
    if grid is None:
        grid = _fine_grid(animation)
    tcps = animation.time_codes_per_second
    rows = _rows(shown)
    fig, axes = plt.subplots(len(rows), len(shown), figsize=(width / dpi, height / dpi), dpi=dpi, squeeze=False,
                             sharex="col", layout="constrained")
    panels = _Panels(grid, methods, tcps, translation)
    prefix = _common_prefix([t.name for t in shown])
    title_width = max(12, int(width / len(shown) / 8))  # about 8 pixels per character at 9 pt
    for column, track in enumerate(shown):
        panels.sample(track)
        for r, row in enumerate(rows):
            _draw_cell(panels, axes[r, column], track, row)
        top = axes[0, column]
        top.set_title(_short(track.name[len(prefix):], title_width), fontsize=9)
        seconds = top.secondary_xaxis("top", functions=(lambda t: t / tcps, lambda s: s * tcps))
        seconds.xaxis.set_major_formatter(lambda value, _: f"{value:g} s")
        seconds.tick_params(labelsize=8)
        axes[-1, column].set_xlabel("time code")
    for r, row in enumerate(rows):
        axes[r, 0].set_ylabel(_ROWS[row], fontsize=9)
    _legends(axes, rows)
    count = f"{len(shown)} track(s)" if not left_out else f"{len(shown)} of {len(animation.tracks)} tracks"
    heading = f"{', '.join(methods)} on {count}" if "rotations" in rows else count
    heading += (f" under {prefix}" if prefix else "") + f", {tcps:g} time codes per second"
    if translation != "linear" and any(r in rows for r in ("translations", "scales")):
        heading += f", {translation} translations"
    fig.suptitle(f"{title}: {heading}" if title else heading)
    if left_out:
        names = ", ".join(_short(t.name, 30) for t in left_out[:8]) + (", ..." if len(left_out) > 8 else "")
        fig.supxlabel(f"left out: {names}" + (f"; {hint}" if hint else ""), fontsize=9, color="C3")
    return fig


def plot(animation: Animation, path: str, methods: Sequence[str] = ("slerp",), grid: np.ndarray | None = None,
         width: int = 1400, height: int = 900, dpi: int = 100, title: str | None = None,
         translation: str = "linear", hint: str | None = None) -> list[str]:
    """Draw :func:`figure` into `path` (its suffix picks png, svg or pdf).

    Returns
    -------
    list of str
        The names of the tracks left out (beyond :data:`MAX_TRACKS`).
    """
    plt = _pyplot()
    fig = figure(animation, methods, grid, width, height, dpi, title, translation, hint)
    try:
        fig.savefig(path, format=os.path.splitext(path)[1][1:].lower() or None)
    finally:
        plt.close(fig)
    return [t.name for t in choose_tracks(animation.tracks)[1]]
