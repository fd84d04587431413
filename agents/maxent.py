"""Maximum-entropy IRL (Ziebart, Maas, Bagnell & Dey 2008).

The expert is modelled as exponentially more likely to follow trajectories of higher reward:
P(tau) ~ exp(sum_t R(s_t)), with R(s) = w . phi(s) linear in the state features of
``agents.feature_matching``. The demonstrations' log-likelihood then has the gradient
mu_E - mu(pi_w): the expert's feature expectations minus those of the maximum-entropy policy for
the current reward. Ziebart computes mu(pi_w) by dynamic programming on a known, discrete MDP;
here the soft-optimal policy is approximated by PPO with an entropy bonus (``ent_coef``) run for
``rounds_per_iteration`` rollouts per reward, and mu(pi_w) is estimated from its rollouts.
Each iteration takes one Adam step of ascent on w (``reward_learning_rate``) with an L2 penalty
(``reward_l2``) that keeps w bounded where the features cannot be matched exactly.

The margin ||mu_E - mu|| is logged each iteration; training stops once it is <= ``epsilon``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from roadmimic.agents.feature_matching import FeatureMatchingIRL
from roadmimic.agents.rl import PPOConfig


@dataclasses.dataclass
class MaxEntConfig(PPOConfig):
    ent_coef: float = 0.01  # the entropy of the maximum-entropy policy, approximately
    reward_learning_rate: float = 0.05  # Adam step size of the ascent on w
    reward_l2: float = 0.01  # gradient mu_E - mu - reward_l2 * w
    epsilon: float = 0.05  # stop when the margin ||mu_E - mu|| is this small
    rounds_per_iteration: int = 3  # PPO rollouts with one w before the next gradient step

    def __post_init__(self):
        super().__post_init__()
        if self.rounds_per_iteration < 1 or self.reward_learning_rate <= 0:
            raise ValueError("rounds_per_iteration must be >= 1, reward_learning_rate > 0")
        if self.reward_l2 < 0:
            raise ValueError("reward_l2 must be >= 0")


class MaxEntIRL(FeatureMatchingIRL):
    name = "maxent"
    needs = frozenset({"demonstrations", "env_access"})
    summary = ("MaxEnt IRL: linear reward, gradient mu_E - mu_pi with an entropy-regularised "
               "PPO policy (Ziebart et al. 2008)")
    Config = MaxEntConfig

    def start(self, task) -> None:
        super().start(task)
        self._w = torch.nn.Parameter(self.linear.w.clone())
        self._w_opt = torch.optim.Adam([self._w], lr=self.config.reward_learning_rate)

    def choose_weights(self, mu: np.ndarray) -> tuple[np.ndarray, float]:
        """One ascent step on the log-likelihood, gradient mu_E - mu - l2 * w; the margin is
        ||mu_E - mu||."""
        gradient = self.mu_expert - mu - self.config.reward_l2 * self._w.detach().numpy()
        self._w.grad = -torch.as_tensor(gradient, dtype=torch.float32)  # Adam minimises
        self._w_opt.step()
        return self._w.detach().numpy().astype(np.float64), float(np.linalg.norm(
            self.mu_expert - mu))
