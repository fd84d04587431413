"""Shared fixtures: short copies of suite scenarios, so end-to-end tests stay fast."""

from __future__ import annotations

# first: the tests run on the pinned numeric platform, as runs do (envs/numerics.py)
from roadmimic.envs import numerics  # noqa: F401  # isort: skip

import os

import pytest
import torch

from tests.helpers import short_copy

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# Small MLPs: one thread per worker is fastest, and two xdist workers must not fight over cores.
torch.set_num_threads(1)


@pytest.fixture
def short_scenario(tmp_path):
    return lambda name, horizon=10: short_copy(tmp_path, name, horizon)


@pytest.fixture(scope="session")
def scenario_copy():
    """``short_copy`` for module-scoped fixtures (which cannot use ``short_scenario``)."""
    return short_copy
