"""Linear-reward IRL by feature matching: what apprenticeship learning and MaxEnt IRL share.

The reward is linear in state features, R(s) = w . phi(s), so a policy's value under it is
w . mu(pi) with mu(pi) = E[sum_t gamma^t phi(s_t)] the policy's *feature expectations*: matching
the expert's mu_E matches its value under every such reward (Abbeel & Ng 2004), and mu_E - mu(pi)
is the gradient of the demonstrations' log-likelihood under the maximum-entropy model (Ziebart et
al. 2008). The methods differ in how they pick w from the feature expectations seen so far
(``apprenticeship``: projection or max-margin; ``maxent``: gradient ascent).

phi(s) = [1, u, u^2] with u the observation standardised by the expert's mean and 3 std, clipped
to [-1, 1] (so phi is in [0, 1], as Abbeel & Ng assume): the constant rewards staying on the road
(a vehicle that crashes early collects less of it than the expert), u^2 lets a linear reward
prefer the expert's typical values. The weights w are saved (``reward_weights()``);
``reward(obs, action, next_obs)`` evaluates w . phi(obs).

A vehicle's trajectory may span rollouts (the sampler keeps driving between them), so the
discounted feature sums are accumulated per trajectory as rollouts arrive, and mu(pi) of an
iteration is the mean over the trajectories that *ended* during it (collision, horizon, arrival):
only whole trajectories, never a tail without its start or a start without its end.
"""

from __future__ import annotations

import numpy as np
import torch

from roadmimic.agents.api import Task
from roadmimic.agents.ppo import Rollout
from roadmimic.agents.rl import PPOImitation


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


def discounted_sums(traj: np.ndarray, step: np.ndarray, phi: np.ndarray, gamma: float
                    ) -> dict[int, np.ndarray]:
    """sum_t gamma^age phi(s_t) per trajectory id, over the given rows."""
    weighted = (gamma ** step.astype(np.float64))[:, None] * phi
    ids, inverse = np.unique(traj, return_inverse=True)
    sums = np.zeros((len(ids), phi.shape[1]))
    np.add.at(sums, inverse, weighted)
    return {int(t): sums[k] for k, t in enumerate(ids)}


class FeatureMatchingIRL(PPOImitation):
    """Base class: PPO on w . phi(s); ``choose_weights(mu)`` gives the next w and the method's
    margin after each iteration of ``rounds_per_iteration`` rounds, from the learner's new
    feature expectations ``mu``."""

    def _build(self) -> None:
        super()._build()
        self.linear = LinearReward(int(np.prod(self.observation_space.shape)))

    def start(self, task: Task) -> None:
        expert = task.demonstrations()
        self.linear.mean.copy_(torch.as_tensor(expert.obs.mean(0)))
        self.linear.std.copy_(torch.as_tensor(3.0 * expert.obs.std(0) + 1e-3))
        sums = discounted_sums(expert.traj, expert.step, self.linear.features(expert.obs),
                               self.config.gamma)
        self.mu_expert = np.mean(list(sums.values()), axis=0)
        self._partial: dict[int, np.ndarray] = {}  # running sums of unfinished trajectories
        self._finished: list[np.ndarray] = []  # sums of trajectories ended this iteration
        self.linear.w.copy_(torch.as_tensor(self.initial_weights(), dtype=torch.float32))
        self.margins: list[float] = []

    def initial_weights(self) -> np.ndarray:
        return self.mu_expert / np.linalg.norm(self.mu_expert)

    def choose_weights(self, mu: np.ndarray) -> tuple[np.ndarray, float]:
        raise NotImplementedError

    def training_reward(self, rollout: Rollout) -> np.ndarray:
        return self.linear(rollout.obs).astype(np.float64)

    def after_rollout(self, task: Task, rollout: Rollout, round_: int) -> dict[str, float]:
        self._accumulate(rollout)
        if round_ % self.config.rounds_per_iteration and round_ > 1:  # round 1: a first step
            return {}
        if not self._finished:
            return {"trajectories": 0.0}
        mu = np.mean(self._finished, axis=0)
        count = len(self._finished)
        self._finished = []
        w, margin = self.choose_weights(mu)
        self.margins.append(margin)
        self.extra["margins"] = self.margins
        self.extra["reward_weights"] = [float(v) for v in w]
        self.linear.w.copy_(torch.as_tensor(w, dtype=torch.float32))
        self.converged = self.converged or margin <= self.config.epsilon
        return {"margin": margin, "trajectories": float(count)}

    def _accumulate(self, rollout: Rollout) -> None:
        sums = discounted_sums(rollout.traj, rollout.step, self.linear.features(rollout.obs),
                               self.config.gamma)
        for t, s in sums.items():
            self._partial[t] = self._partial.get(t, 0.0) + s
        ended = rollout.traj[rollout.terminated | rollout.truncated]
        for t in np.unique(ended).tolist():
            self._finished.append(self._partial.pop(t))

    def reward_weights(self) -> np.ndarray:
        """w of the learned reward w . phi(s) (phi in the module docstring)."""
        return self.linear.w.numpy().copy()

    def reward(self, obs, actions, next_obs) -> np.ndarray:
        return self.linear(np.atleast_2d(obs))

    def modules(self):
        return {"policy": self.policy, "reward": self.linear}
