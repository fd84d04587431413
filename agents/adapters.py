"""A single-agent Gymnasium env as a one-agent ParallelEnv, so every method runs on classic control.

The adapter follows the per-vehicle env's conventions: one agent ``agent_0`` that leaves when its
episode ends (``agents`` becomes empty), observations for it on the step it ends, and an optional
scripted expert (``expert(obs) -> action``) exposed as the same oracle interface as
``envs.expert_for`` (``label(agents) -> {agent: action}``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

AGENT = "agent_0"


class GymParallelEnv(ParallelEnv):
    metadata = {"render_modes": [], "name": "gym_parallel"}

    def __init__(self, env: gym.Env, expert: Callable[[np.ndarray], Any] | None = None):
        self.env = env
        self.expert = expert
        self.possible_agents = [AGENT]
        self.agents: list[str] = []
        self._obs: np.ndarray | None = None
        self.metadata = {**self.metadata, "name": f"gym_parallel/{env.spec.id if env.spec else ''}"}

    def observation_space(self, agent: str) -> gym.Space:
        return self.env.observation_space

    def action_space(self, agent: str) -> gym.Space:
        return self.env.action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.env.action_space.seed(seed)
        self._obs = np.asarray(obs, dtype=np.float32)
        self.agents = [AGENT]
        return {AGENT: self._obs}, {AGENT: info}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            return {}, {}, {}, {}, {}
        obs, reward, term, trunc, info = self.env.step(actions[AGENT])
        self._obs = np.asarray(obs, dtype=np.float32)
        if term or trunc:
            self.agents = []
        return ({AGENT: self._obs}, {AGENT: float(reward)}, {AGENT: bool(term)},
                {AGENT: bool(trunc)}, {AGENT: info})

    def oracle(self) -> ExpertOracle:
        if self.expert is None:
            raise ValueError("this env has no scripted expert")
        return ExpertOracle(self)

    def close(self) -> None:
        self.env.close()


class ExpertOracle:
    """The scripted expert labelling the adapter's current observation."""

    def __init__(self, env: GymParallelEnv):
        self.env = env
        self.queries = 0

    def label(self, agents: list[str] | None = None) -> dict[str, Any]:
        agents = list(self.env.agents if agents is None else agents)
        self.queries += len(agents)
        return {a: np.asarray(self.env.expert(self.env._obs)) for a in agents}


def cartpole_expert(obs: np.ndarray) -> int:
    """A linear controller that balances CartPole-v1 for the full 500 steps from every seed tried
    (pole angle and angular velocity first, cart position and velocity to stay centred)."""
    x, x_dot, theta, theta_dot = (float(v) for v in obs)
    return int(10.0 * theta + 2.0 * theta_dot + 0.1 * x + 0.5 * x_dot > 0)


def oracle_for(env: Any) -> Any:
    """The expert oracle of a roadmimic env or of a ``GymParallelEnv`` with a scripted expert."""
    if isinstance(env, GymParallelEnv):
        return env.oracle()
    from roadmimic import envs

    return envs.expert_for(env)
