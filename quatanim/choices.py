"""The names of the interpolation choices, importable without numpy.

The command line builds its ``--help`` from these tuples, and ``--help`` must
not pay for importing numpy; :mod:`quatanim.interpolate` re-exports them.
"""

__all__ = ["CUBICSPLINE", "EXTRAPOLATIONS", "METHODS", "REDUCE_CHOICES", "REDUCE_METHODS", "TRANSLATION_MODES"]

#: Rotation interpolation methods (``method``).
METHODS = ("slerp", "squad", "spline", "nlerp", "step")
#: What happens outside a track's keys (``extrapolate``).
EXTRAPOLATIONS = ("hold", "cycle", "error")
#: Translation (and scale) interpolation (``translation``).
TRANSLATION_MODES = ("linear", "cubic")
#: How reduced keys are interpolated (``quatanim reduce``; also JSON's per-track ``interpolation``).
REDUCE_METHODS = ("slerp", "squad", "step")
#: ``quatanim reduce`` also makes glTF CUBICSPLINE keys (tangents chosen by quatanim; glTF output only).
CUBICSPLINE = "cubicspline"
REDUCE_CHOICES = (*REDUCE_METHODS, CUBICSPLINE)


def check_choice(value: str, name: str, choices: tuple[str, ...]) -> None:
    """Refuse `value` unless it is one of `choices`, naming the parameter `name`."""
    if value not in choices:
        from .errors import OptionError

        raise OptionError(f"Expected `{name}` to be one of {', '.join(map(repr, choices))}, got {value!r}.", name)
