"""Maximum-entropy IRL (Ziebart, Maas, Bagnell & Dey 2008).

The expert is modelled as exponentially more likely to follow trajectories of higher reward:
P(tau) ~ exp(sum_t R(s_t)), with R(s) = w . phi(s) linear in the state features of
``agents.feature_matching``. The demonstrations' log-likelihood then has the gradient
mu_E - mu(pi_w): the expert's feature expectations minus those of the maximum-entropy policy for
the current reward. Ziebart computes mu(pi_w) by dynamic programming on a known, discrete MDP;
here the soft-optimal policy is approximated by PPO with an entropy bonus (``ent_coef``) run for
``rounds_per_iteration`` rollouts per reward, and mu(pi_w) is estimated from its rollouts.
Each iteration takes one step of gradient ascent on w, from w = 0 (the mode of the L2 prior),
w += lr (mu_E - mu - l2 w) / ||mu_E|| (``reward_learning_rate``, ``reward_l2``): plain gradient
steps, so the features the policy is furthest from matching move the reward most (a
per-coordinate normalisation such as Adam's would move every weight alike), in units of the
expert's own feature scale; the L2 term keeps w bounded where the features cannot be matched
exactly. PPO sees the reward scaled (``reward_scale``, on by default): w grows as it is learned,
and unscaled returns in the hundreds left the actor unmoved on ``highway``.

The margin ||mu_E - mu|| is logged each iteration; training stops once it is <= ``epsilon``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from roadmimic.agents.feature_matching import FeatureMatchingIRL
from roadmimic.agents.rl import PPOConfig


@dataclasses.dataclass
class MaxEntConfig(PPOConfig):
    ent_coef: float = 0.01  # the entropy of the maximum-entropy policy, approximately
    reward_learning_rate: float = 0.2  # ascent step on w, per unit of ||mu_E||
    reward_l2: float = 0.01  # gradient mu_E - mu - reward_l2 * w
    epsilon: float = 0.05  # stop when the margin ||mu_E - mu|| is this small
    rounds_per_iteration: int = 3  # PPO rollouts with one w before the next gradient step
    reward_scale: bool = True  # w grows as it is learned (agents.rl)


class MaxEntIRL(FeatureMatchingIRL):
    name = "maxent"
    needs = frozenset({"demonstrations", "env_access"})
    summary = ("MaxEnt IRL: linear reward, gradient mu_E - mu_pi with an entropy-regularised "
               "PPO policy (Ziebart et al. 2008)")
    Config = MaxEntConfig
    version = 3  # 2: w starts at 0, the reward is scaled for PPO; 3: Adam's fused kernel

    def initial_weights(self) -> np.ndarray:
        """w = 0, the mode of the L2 prior: the first gradient step then points along
        mu_E - mu_0, away from what the initial policy does. (Starting at mu_E's direction pays
        the squared features for being far from the expert's typical values, which the small
        steps take long to undo.)"""
        return np.zeros_like(self.mu_expert)

    def choose_weights(self, mu: np.ndarray) -> tuple[np.ndarray, float]:
        """One ascent step on the log-likelihood, gradient mu_E - mu - l2 * w; the margin is
        ||mu_E - mu||."""
        cfg = self.config
        w = self.linear.w.numpy().astype(np.float64)
        gradient = self.mu_expert - mu - cfg.reward_l2 * w
        w = w + cfg.reward_learning_rate * gradient / np.linalg.norm(self.mu_expert)
        return w, float(np.linalg.norm(self.mu_expert - mu))
