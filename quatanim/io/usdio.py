"""Deprecated alias of :mod:`quatanim.io.usd` (the USD adapter became a package in 0.2.0).

Kept because 0.2.0 announced it; nothing in quatanim imports it. Import
:mod:`quatanim.io.usd` instead: this module will be removed in a later release.
"""

import warnings

from .usd import *  # noqa: F403
from .usd import __all__, dumps, read, write  # noqa: F401

warnings.warn("quatanim.io.usdio is deprecated; import quatanim.io.usd instead", DeprecationWarning, stacklevel=2)
