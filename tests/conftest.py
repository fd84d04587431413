"""Shared fixtures: short copies of suite scenarios, so end-to-end tests stay fast."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
import torch

from roadmimic.envs.scenario import SCENARIO_DIR

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# Small MLPs: one thread per worker is fastest, and two xdist workers must not fight over cores.
torch.set_num_threads(1)


def short_copy(directory: Path, name: str, horizon: float) -> Path:
    """A copy of suite scenario ``name`` with the base horizon set to ``horizon`` seconds."""
    text = (SCENARIO_DIR / f"{name}.yaml").read_text()
    text, n = re.subn(r"(?m)^  horizon: .*$", f"  horizon: {horizon}", text, count=1)
    assert n == 1, f"{name}.yaml has no base timing.horizon"
    path = directory / f"{name}.yaml"
    path.write_text(text)
    return path


@pytest.fixture
def short_scenario(tmp_path):
    return lambda name, horizon=10: short_copy(tmp_path, name, horizon)
