"""Helpers shared by test modules (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

from roadmimic.agents import Budget
from roadmimic.agents.adapters import GymParallelEnv, cartpole_expert
from roadmimic.agents.tasks import gym_task
from roadmimic.data.rollout import collect
from roadmimic.envs.scenario import SCENARIO_DIR


def short_copy(directory: Path, name: str, horizon: float) -> Path:
    """A copy of suite scenario ``name`` with the base horizon set to ``horizon`` seconds."""
    text = (SCENARIO_DIR / f"{name}.yaml").read_text()
    text, n = re.subn(r"(?m)^  horizon: .*$", f"  horizon: {horizon}", text, count=1)
    assert n == 1, f"{name}.yaml has no base timing.horizon"
    path = directory / f"{name}.yaml"
    path.write_text(text)
    return path


TINY_BUDGET = Budget(env_steps=512)  # what the RL methods train on in the quick tests


def cartpole_task(seed: int = 0, budget: Budget = TINY_BUDGET, episodes: int = 4):
    return gym_task("CartPole-v1", cartpole_expert, demo_episodes=episodes, seed=seed,
                    budget=budget)


def mean_return(agent, episodes: int = 10) -> float:
    env = GymParallelEnv(gym.make("CartPole-v1"))
    agent.bind(env)
    roll = collect(env, lambda obs, labels: agent.act(obs), episodes=episodes, seed=777,
                   on_reset=agent.reset)
    return float(np.mean(roll.returns))


# a small BC submission to the smoke suite, the one the submission tests start from
SUBMISSION = """name: bc-small
authors: [Test Author]
agent:
  method: bc
  settings: {epochs: 3, hidden: [16, 16]}
suite: smoke
seeds: 1
"""


def edit_config(change: Callable[[dict], None]) -> Callable[[Path], None]:
    """A change to a policy directory's ``config.json``: ``change`` edits its data in place."""
    def apply(target: Path) -> None:
        file = target / "config.json"
        data = json.loads(file.read_text())
        change(data)
        file.write_text(json.dumps(data))
    return apply
