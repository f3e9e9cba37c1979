"""Shared fixtures for the quatanim tests; reference helpers are in helpers.py."""

from __future__ import annotations

import os

import numpy as np
import pytest
from gltf_node import node_tools  # noqa: F401 - a session fixture for every test module
from hypothesis import settings

# CI explores the same examples on every run (a build step must not fail at random); a developer's runs
# keep exploring new ones, with hypothesis's example database.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)
