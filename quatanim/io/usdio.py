"""Compatibility alias: the USD adapter is the package :mod:`quatanim.io.usd`."""

from .usd import *  # noqa: F403
from .usd import __all__, dumps, read, write  # noqa: F401
