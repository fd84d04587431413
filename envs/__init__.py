"""Scenarios as per-vehicle PettingZoo envs on highway-env and SUMO, with queryable experts.

Each simulator is a ``envs.backends.Backend`` registered by its own package (``envs/highway``,
``envs/sumo``); none is imported until a scenario of it is made.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

# first: the numeric platform is pinned before numpy loads (core/numerics.py)
from roadmimic.core import numerics  # noqa: F401  # isort: skip
from roadmimic.envs import backends
from roadmimic.envs.base import Expert, RoadmimicEnv
from roadmimic.envs.records import KINEMATIC_FIELDS, KinematicRecord
from roadmimic.envs.scenario import (
    Scenario,
    ScenarioError,
    iter_scenarios,
    load_scenario,
    scenario_files,
    scenario_from_text,
)

__all__ = ["KINEMATIC_FIELDS", "Expert", "KinematicRecord", "RoadmimicEnv", "Scenario",
           "ScenarioError", "backends", "expert_for", "iter_scenarios", "load_scenario", "make",
           "scenario_files", "scenario_from_text"]


def make(name_or_path: str | Path | Scenario, split: str = "train", seed: int | None = None,
         render_mode: str | None = None, **overrides: Any) -> RoadmimicEnv:
    """A scenario split as a ``pettingzoo.ParallelEnv``.

    ``overrides`` are nested mappings merged into the scenario before validation, e.g.
    ``make("highway", timing={"horizon": 10})``; ``make("highway", engine="stock")`` runs
    highway-env's plain code paths instead of the (identical, faster) default engine.
    """
    if isinstance(name_or_path, Scenario):
        scenario = name_or_path if not overrides else scenario_from_text(
            name_or_path.text, name_or_path.file, base=name_or_path.base, **overrides)
    else:
        scenario = load_scenario(name_or_path, **overrides)
    cfg = scenario.config(split)
    backend = backends.env_class(cfg)(cfg, scenario, render_mode=render_mode)
    return RoadmimicEnv(scenario, split, backend, seed=seed, render_mode=render_mode)


def expert_for(env: RoadmimicEnv) -> Expert:
    """The expert oracle of ``env``: labels the env's current state for every live agent."""
    return Expert(env)
