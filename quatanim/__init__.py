"""quatanim: exact quaternion keyframe resampling for asset pipelines.

>>> import quatanim
>>> anim = quatanim.load("samples/arm.json")        # doctest: +SKIP
>>> baked = anim.resample(fps=60, method="squad")     # doctest: +SKIP
>>> quatanim.save(baked, "arm_baked.json")            # doctest: +SKIP

Quaternions are float64 arrays (..., 4) in (w, x, y, z) order with the Hamilton
product; rotations are active (``v' = q v q^-1``); times are in time codes.

The names below are imported on first use (a module ``__getattr__``), so that
``import quatanim`` and ``quatanim --help`` do not pay for numpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__

if TYPE_CHECKING:
    from .errors import InvalidDataError, OptionError, OutputError, QuatanimError, UnsupportedFormatError
    from .io import load, load_clips, save
    from .model import Animation, Track
    from .reduction import reduce

# Public name -> the module that defines it.
_LAZY = {
    "Animation": "model",
    "Track": "model",
    "InvalidDataError": "errors",
    "OptionError": "errors",
    "OutputError": "errors",
    "QuatanimError": "errors",
    "UnsupportedFormatError": "errors",
    "load": "io",
    "load_clips": "io",
    "save": "io",
    "reduce": "reduction",
}

__all__ = [
    "Animation",
    "InvalidDataError",
    "OptionError",
    "OutputError",
    "QuatanimError",
    "Track",
    "UnsupportedFormatError",
    "__version__",
    "load",
    "load_clips",
    "reduce",
    "save",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'quatanim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
