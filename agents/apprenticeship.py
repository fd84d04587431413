"""Apprenticeship learning via IRL (Abbeel & Ng 2004), projection method.

The reward is linear in state features, R(s) = w . phi(s), so a policy's value is w . mu(pi) with
mu(pi) = E[sum_t gamma^t phi(s_t)] its *feature expectations*. Matching the expert's mu_E
therefore matches its value under every such reward. The projection algorithm: keep mu_bar, the
closest point to mu_E found so far on the segment to each new policy's mu_i; set
w = mu_E - mu_bar, run RL (PPO) on w . phi, estimate mu_i from the new policy's rollouts, project
again; the margin t = ||mu_E - mu_bar|| falls, and training stops once t <= epsilon.

phi(s) = [1, u, u^2] with u the observation standardised by the expert's mean and std, clipped to
[-1, 1] (so phi is in [0, 1], as the paper assumes): the constant rewards staying in the episode,
u^2 lets a linear reward prefer the expert's typical values. The weights w are saved and are
readable with ``reward_weights()``; ``reward(obs, action, next_obs)`` evaluates w . phi(obs).
Feature expectations of the learner are estimated from each iteration's last PPO rollout: the sum
of gamma^age phi(s) over the rows of trajectories that start in it, divided by their number.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from roadmimic.agents.api import Task
from roadmimic.agents.data.transitions import Transitions
from roadmimic.agents.rl import PPOConfig, PPOImitation


@dataclasses.dataclass
class ApprenticeshipConfig(PPOConfig):
    epsilon: float = 0.05  # stop when the margin ||mu_E - mu_bar|| is this small
    rounds_per_iteration: int = 5  # PPO rollouts with one w before the next projection step


class LinearReward(torch.nn.Module):
    """w . phi(s), with phi's standardisation statistics (all buffers, saved with the policy)."""

    def __init__(self, obs_dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))
        self.register_buffer("w", torch.zeros(1 + 2 * obs_dim))

    def features(self, obs: np.ndarray) -> np.ndarray:
        u = np.clip((np.asarray(obs, np.float32) - self.mean.numpy()) / self.std.numpy(), -1, 1)
        return np.concatenate([np.ones((len(u), 1), np.float32), u, u * u], axis=1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.features(obs) @ self.w.numpy()


class Apprenticeship(PPOImitation):
    name = "apprenticeship"
    needs = frozenset({"demonstrations", "env_access"})
    summary = "apprenticeship IRL: linear reward, feature-expectation projection (Abbeel & Ng 2004)"
    Config = ApprenticeshipConfig

    def _build(self) -> None:
        super()._build()
        self.linear = LinearReward(int(np.prod(self.observation_space.shape)))

    def feature_expectations(self, data: Transitions) -> np.ndarray:
        # only trajectories that start in ``data``: the tail of one begun in an earlier rollout
        # would add features without its start, inflating mu (and so rewarding early crashes)
        data = data.take(np.flatnonzero(np.isin(data.traj, data.traj[data.step == 0])))
        starts = max(1, int((data.step == 0).sum()))
        weights = self.config.gamma ** data.step.astype(np.float64)
        return (weights[:, None] * self.linear.features(data.obs)).sum(0) / starts

    def start(self, task: Task) -> None:
        self._build()
        expert = task.demonstrations()
        self.linear.mean.copy_(torch.as_tensor(expert.obs.mean(0)))
        self.linear.std.copy_(torch.as_tensor(3.0 * expert.obs.std(0) + 1e-3))
        self.mu_expert = self.feature_expectations(expert)
        self.mu_bar: np.ndarray | None = None
        self.linear.w.copy_(torch.as_tensor(self.mu_expert / np.linalg.norm(self.mu_expert)))
        self.margins: list[float] = []

    def training_reward(self, obs, actions, next_obs) -> np.ndarray:
        return self.linear(obs).astype(np.float32)

    def after_rollout(self, task: Task, generated: Transitions, round_: int) -> dict[str, float]:
        if round_ % self.config.rounds_per_iteration and round_ > 1:
            return {}
        mu = self.feature_expectations(generated)
        if self.mu_bar is None:
            self.mu_bar = mu
        else:  # project mu_E onto the line through mu_bar and mu (Abbeel & Ng, section 3.1)
            d = mu - self.mu_bar
            if d @ d > 0:
                step = float(np.clip(d @ (self.mu_expert - self.mu_bar) / (d @ d), 0.0, 1.0))
                self.mu_bar = self.mu_bar + step * d
        w = self.mu_expert - self.mu_bar
        margin = float(np.linalg.norm(w))
        self.margins.append(margin)
        self.extra["margins"] = self.margins
        self.extra["reward_weights"] = w.tolist()
        self.linear.w.copy_(torch.as_tensor(w, dtype=torch.float32))
        self.converged = margin <= self.config.epsilon
        return {"margin": margin}

    def reward_weights(self) -> np.ndarray:
        """w of the learned reward w . phi(s) (phi documented in the module docstring)."""
        return self.linear.w.numpy().copy()

    def reward(self, obs, actions, next_obs) -> np.ndarray:
        return self.linear(np.atleast_2d(obs))

    def modules(self):
        return {"policy": self.policy, "reward": self.linear}
