"""The calibration drivers (``roadmimic.data.drivers``) behind the agent API.

``BASELINE_AGENTS`` exposes the expert, uniform random actions and constant velocity as
``Agent``s, like every learned method: they fix the two ends of every normalised score.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from roadmimic import envs
from roadmimic.agents.api import Agent, Task
from roadmimic.data.drivers import ConstantVelocityPolicy, ExpertPolicy, RandomPolicy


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
