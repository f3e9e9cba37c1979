"""quatanim: exact quaternion keyframe resampling for asset pipelines.

>>> import quatanim
>>> anim = quatanim.load("samples/arm.json")        # doctest: +SKIP
>>> baked = anim.resample(fps=60, method="squad")     # doctest: +SKIP
>>> quatanim.save(baked, "arm_baked.json")            # doctest: +SKIP

Quaternions are float64 arrays (..., 4) in (w, x, y, z) order with the Hamilton
product; rotations are active (``v' = q v q^-1``); times are in time codes.
"""

from ._version import __version__
from .errors import InvalidDataError, OutputError, QuatanimError, UnsupportedFormatError
from .io import load, save
from .model import Animation, Track
from .reduce import reduce  # the function; the module stays importable as quatanim.reduce via sys.modules

__all__ = [
    "Animation",
    "InvalidDataError",
    "OutputError",
    "QuatanimError",
    "Track",
    "UnsupportedFormatError",
    "__version__",
    "load",
    "reduce",
    "save",
]
