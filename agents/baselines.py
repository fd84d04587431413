"""Calibration policies: the expert itself, uniform random actions, and constant velocity.

They fix the two ends of every normalised score (expert = 1, random / constant velocity = 0). Each
acts for all live agents at once: ``act(observations) -> {agent: action}``. ``BASELINE_AGENTS``
exposes them through the agent API (``agents.api.Agent``), like every learned method.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

import envs
from agents.api import Agent, Task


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


BASELINES = {cls.name: cls for cls in (ExpertPolicy, RandomPolicy, ConstantVelocityPolicy)}


@dataclasses.dataclass
class NoSettings:
    """Baselines have nothing to set."""


class BaselineAgent(Agent):
    """A calibration policy behind the agent API: nothing to fit, it acts once ``bind(env)`` has
    given it the env it drives (the expert must see the simulator state it labels)."""

    Config = NoSettings
    policy_class: ClassVar[type]

    def __init__(self, config=None, *, seed: int = 0, **settings):
        super().__init__(config, seed=seed, **settings)
        self.policy = None

    def fit(self, task: Task) -> None:
        self.log(epoch=0)

    def bind(self, env: envs.RoadmimicEnv) -> None:
        self.policy = self.policy_class(env, seed=self.seed)

    def act(self, observations, deterministic: bool = True):
        if self.policy is None:
            raise RuntimeError(f"{self.name}: call bind(env) before act()")
        return self.policy.act(observations)

    def _build(self) -> None:
        pass


def _baseline(policy: type, needs: frozenset[str], summary: str) -> type[BaselineAgent]:
    return type(f"{policy.__name__}Agent", (BaselineAgent,),
                {"name": policy.name, "needs": needs, "summary": summary, "policy_class": policy,
                 "__doc__": summary})


BASELINE_AGENTS = {
    cls.name: cls for cls in (
        _baseline(ExpertPolicy, frozenset({"expert_queries"}),
                  "the scenario's rule-based expert (IDM + MOBIL / SUMO's models): the ceiling"),
        _baseline(RandomPolicy, frozenset(), "uniform random actions: the floor"),
        _baseline(ConstantVelocityPolicy, frozenset(),
                  "zero acceleration, keep lane / straight wheels: the other floor"),
    )}
