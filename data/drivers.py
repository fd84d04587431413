"""The calibration drivers: the expert itself, uniform random actions, and constant velocity.

They fix the two ends of every normalised score (expert = 1, random / constant velocity = 0) and
drive the scenarios to make demonstrations (``datasets.generate``). Each acts for all live agents
at once: ``act(observations) -> {agent: action}``. ``roadmimic.agents.baselines`` puts them behind
the agent API, like every learned method.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from roadmimic import envs


class ExpertPolicy:
    """The scenario's rule-based expert (``envs.expert_for``); needs the env it labels."""

    name = "expert"

    def __init__(self, env: envs.RoadmimicEnv, seed: int | None = None):
        self.expert = envs.expert_for(env)

    def act(self, observations: dict[str, Any]) -> dict[str, np.ndarray]:
        return self.expert.label(list(observations))


class RandomPolicy:
    """Uniform over the action space, from its own seeded generator (not the env's)."""

    name = "random"

    def __init__(self, env: envs.RoadmimicEnv, seed: int | None = None):
        self.space = env.action_space(env.possible_agents[0])
        self.rng = np.random.default_rng(seed)

    def act(self, observations: dict[str, Any]) -> dict[str, np.ndarray]:
        out = {}
        for agent in observations:
            if hasattr(self.space, "nvec"):
                out[agent] = self.rng.integers(0, self.space.nvec).astype(np.int64)
            elif hasattr(self.space, "n"):  # Discrete, e.g. classic control
                out[agent] = np.int64(self.rng.integers(0, self.space.n))
            else:
                out[agent] = self.rng.uniform(self.space.low, self.space.high).astype(np.float32)
        return out


class ConstantVelocityPolicy:
    """Zero acceleration and keep lane (or straight wheels) for everyone."""

    name = "constant_velocity"

    def __init__(self, env: envs.RoadmimicEnv, seed: int | None = None):
        self.action = env.codec.constant_velocity()

    def act(self, observations: dict[str, Any]) -> dict[str, np.ndarray]:
        return {agent: self.action.copy() for agent in observations}


DRIVERS = {cls.name: cls for cls in (ExpertPolicy, RandomPolicy, ConstantVelocityPolicy)}
