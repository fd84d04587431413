"""Linear-reward IRL by feature matching: what apprenticeship learning and MaxEnt IRL share.

The reward is linear in state features, R(s) = w . phi(s), so a policy's value under it is
w . mu(pi) with mu(pi) = E[sum_t gamma^t phi(s_t)] the policy's *feature expectations*: matching
the expert's mu_E matches its value under every such reward (Abbeel & Ng 2004), and mu_E - mu(pi)
is the gradient of the demonstrations' log-likelihood under the maximum-entropy model (Ziebart et
al. 2008). The methods differ in how they pick w from the feature expectations seen so far
(``apprenticeship``: projection or max-margin; ``maxent``: gradient ascent).

phi(s) = [1, u, u^2, 0] with u the observation standardised by the expert's mean and 3 std,
clipped to [-1, 1] (so phi is in [0, 1], as Abbeel & Ng assume): the constant rewards staying on
the road, u^2 lets a linear reward prefer the expert's typical values. A vehicle that crashes or
leaves the road enters an *absorbing state* (Kostrikov et al. 2019) with phi = [0, ..., 0, 1] at
every later step up to the horizon H (the expert's longest trajectory), both in the feature
expectations and, through ``terminal_value``, in PPO's returns. Without it a linear reward that
is negative on the learner's states would pay the policy to crash early (the termination bias);
with it, w's last weight prices the crash itself. The weights w are saved
(``reward_weights()``); ``reward(obs, action, next_obs)`` evaluates w . phi(obs).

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
        self.register_buffer("w", torch.zeros(2 + 2 * obs_dim))

    def features(self, obs: np.ndarray) -> np.ndarray:
        u = np.clip((np.asarray(obs, np.float32) - self.mean.numpy()) / self.std.numpy(), -1, 1)
        n = len(u)
        return np.concatenate([np.ones((n, 1), np.float32), u, u * u,
                               np.zeros((n, 1), np.float32)], axis=1)

    @property
    def absorbing(self) -> float:
        """The reward of a step in the absorbing state (w's last weight)."""
        return float(self.w[-1])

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


def absorbing_weight(first: np.ndarray | int, horizon: np.ndarray | int, gamma: float
                     ) -> np.ndarray:
    """sum_{t = first}^{horizon - 1} gamma^t: the discounted time spent in the absorbing state
    from age ``first`` to the horizon (0 where ``first >= horizon``)."""
    horizon = np.asarray(horizon, np.float64)
    first = np.minimum(np.asarray(first, np.float64), horizon)
    if gamma == 1.0:
        return horizon - first
    return (gamma ** first - gamma ** horizon) / (1.0 - gamma)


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
        self.horizon = int(expert.step.max()) + 1
        sums = discounted_sums(expert.traj, expert.step, self.linear.features(expert.obs),
                               self.config.gamma)
        ended = expert.traj[expert.done]  # an expert that failed enters the absorbing state too
        for t, age in zip(ended.tolist(), expert.step[expert.done].tolist()):
            sums[t][-1] += absorbing_weight(age + 1, self.horizon, self.config.gamma)
        self.mu_expert = np.mean(list(sums.values()), axis=0)
        self._partial: dict[int, np.ndarray] = {}  # running sums of unfinished trajectories
        self._finished: list[np.ndarray] = []  # sums of trajectories ended this iteration
        self.linear.w.copy_(torch.as_tensor(self.initial_weights(), dtype=torch.float32))
        self.margins: list[float] = []

    def initial_weights(self) -> np.ndarray:
        """w before the first update: mu_E's direction (apprenticeship replaces it after the
        first rollout, with w = mu_E - mu_0 of the initial policy)."""
        return self.mu_expert / np.linalg.norm(self.mu_expert)

    def choose_weights(self, mu: np.ndarray) -> tuple[np.ndarray, float]:
        raise NotImplementedError

    def training_reward(self, rollout: Rollout) -> np.ndarray:
        return self.linear(rollout.obs).astype(np.float64)

    def terminal_value(self, rollout: Rollout) -> np.ndarray:
        """The absorbing state's discounted reward from the step after a crash to the horizon."""
        steps_left = np.maximum(self.horizon - rollout.step - 1, 0)
        return self.linear.absorbing * absorbing_weight(0, steps_left, self.config.gamma)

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
        for row in np.flatnonzero(rollout.terminated | rollout.truncated).tolist():
            total = self._partial.pop(int(rollout.traj[row]))
            if rollout.terminated[row]:
                total[-1] += absorbing_weight(rollout.step[row] + 1, self.horizon,
                                              self.config.gamma)
            self._finished.append(total)

    def reward_weights(self) -> np.ndarray:
        """w of the learned reward w . phi(s) (phi in the module docstring)."""
        return self.linear.w.numpy().copy()

    def reward(self, obs, actions, next_obs) -> np.ndarray:
        return self.linear(np.atleast_2d(obs))

    def modules(self):
        return {"policy": self.policy, "reward": self.linear}
