"""Tasks to fit agents on: a roadmimic scenario with its demonstrations, or a Gymnasium env with a
scripted expert (the classic-control check of every method)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym

from roadmimic.agents.adapters import GymParallelEnv, oracle_for
from roadmimic.agents.api import Budget, Task
from roadmimic.data.rollout import collect


@dataclasses.dataclass(frozen=True)
class ScenarioEnvs:
    """Makes a scenario split's env from a seed; picklable, so sampler workers can use it."""

    scenario: Any  # roadmimic.envs.Scenario
    split: str

    def __call__(self, seed: int) -> Any:
        from roadmimic import envs

        return envs.make(self.scenario, split=self.split, seed=seed)


@dataclasses.dataclass(frozen=True)
class GymEnvs:
    """Makes a Gymnasium env behind the one-agent adapter, with its scripted expert."""

    env_id: str
    expert: Callable[[Any], Any]  # a module-level function, so it pickles

    def __call__(self, seed: int) -> GymParallelEnv:
        return GymParallelEnv(gym.make(self.env_id), expert=self.expert)


def scenario_task(scenario: Any, *, split: str = "train", demonstrations: Any = None,
                  seed: int = 0, budget: Budget | None = None) -> Task:
    """A task on a roadmimic scenario (name, path or ``envs.Scenario``); ``demonstrations`` is a
    dataset directory or already-loaded ``datasets.load`` demonstrations."""
    from roadmimic import envs
    from roadmimic.data import datasets

    scenario = scenario if isinstance(scenario, envs.Scenario) else envs.load_scenario(scenario)
    if isinstance(demonstrations, (str, Path)):
        demonstrations = datasets.load(Path(demonstrations))
    probe = envs.make(scenario, split=split, seed=seed)
    agent0 = probe.possible_agents[0]
    obs_space, act_space = probe.observation_space(agent0), probe.action_space(agent0)
    probe.close()  # SUMO: one simulation per process, so no env may stay open here
    return Task(name=f"{scenario.name}/{split}", observation_space=obs_space,
                action_space=act_space, seed=seed, budget=budget, demonstrations=demonstrations,
                env_factory=ScenarioEnvs(scenario, split),
                oracle_factory=oracle_for)


def gym_task(env_id: str, expert: Callable[[Any], Any], *, demo_episodes: int = 10,
             seed: int = 0, budget: Budget | None = None) -> Task:
    """A task on a single-agent Gymnasium env (through ``GymParallelEnv``) whose demonstrations
    are ``demo_episodes`` episodes of ``expert``."""
    make = GymEnvs(env_id, expert)
    env = make(seed)
    oracle = env.oracle()
    demos = collect(env, lambda obs, labels: labels, episodes=demo_episodes, seed=seed + 10_000,
                    oracle=oracle).transitions
    space = env.action_space("agent_0"), env.observation_space("agent_0")
    env.close()
    return Task(name=env_id, observation_space=space[1], action_space=space[0], seed=seed,
                budget=budget, demonstrations=demos, env_factory=make,
                oracle_factory=oracle_for)
