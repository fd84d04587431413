"""Apprenticeship learning via IRL (Abbeel & Ng 2004): projection and max-margin.

With a linear reward w . phi(s) (``agents.feature_matching``), find a policy whose feature
expectations mu are close to the expert's mu_E. Each iteration runs RL (PPO) on the current w for
``rounds_per_iteration`` rollouts, estimates the new policy's mu_i, and picks the next w:

- ``algorithm: projection`` (section 3.1): keep mu_bar, the point closest to mu_E found so far on
  the segments to each new mu_i (an orthogonal projection of mu_E onto the line through mu_bar
  and mu_i); w = mu_E - mu_bar.
- ``algorithm: max_margin`` (section 3): w = argmax_{||w|| <= 1} min_j w . (mu_E - mu_j), the
  reward under which the expert beats every policy found so far by the largest margin. By
  duality it is the direction of the point of the convex hull of {mu_E - mu_j} nearest the
  origin, found here by a small quadratic programme over the hull's weights (SLSQP).

The margin t is logged each iteration; training stops once it is <= ``epsilon``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import minimize

from roadmimic.agents.feature_matching import FeatureMatchingIRL
from roadmimic.agents.rl import PPOConfig


@dataclasses.dataclass
class ApprenticeshipConfig(PPOConfig):
    algorithm: str = "projection"  # projection | max_margin
    epsilon: float = 0.05  # stop when the margin ||mu_E - mu|| is this small
    rounds_per_iteration: int = 5  # PPO rollouts with one w before the next step
    reward_scale: bool = True  # ||w|| = ||mu_E - mu_bar|| changes as it is learned (agents.rl)


class Apprenticeship(FeatureMatchingIRL):
    name = "apprenticeship"
    needs = frozenset({"demonstrations", "env_access"})
    summary = ("apprenticeship IRL: linear reward, feature-expectation projection or max-margin "
               "(Abbeel & Ng 2004)")
    Config = ApprenticeshipConfig
    version = 3  # 2: the reward is scaled for PPO; 3: Adam's fused kernel

    def start(self, task) -> None:
        super().start(task)
        self.mu_bar: np.ndarray | None = None
        self.mus: list[np.ndarray] = []

    def choose_weights(self, mu: np.ndarray) -> tuple[np.ndarray, float]:
        """The next w and the margin t (section 3: t = ||mu_E - mu_bar|| for projection, the
        max-margin value for max_margin)."""
        self.mus.append(mu)
        if self.config.algorithm == "max_margin":
            w = max_margin_weights(self.mu_expert, self.mus)
            return w, float(np.linalg.norm(w))
        if self.mu_bar is None:
            self.mu_bar = mu
        else:  # project mu_E onto the line through mu_bar and mu (Abbeel & Ng, section 3.1)
            d = mu - self.mu_bar
            if d @ d > 0:
                step = float(np.clip(d @ (self.mu_expert - self.mu_bar) / (d @ d), 0.0, 1.0))
                self.mu_bar = self.mu_bar + step * d
        w = self.mu_expert - self.mu_bar
        return w, float(np.linalg.norm(w))


def max_margin_weights(mu_expert: np.ndarray, mus: list[np.ndarray]) -> np.ndarray:
    """argmax_{||w|| <= 1} min_j w . (mu_E - mu_j), scaled by the margin it achieves: the point of
    conv{mu_E - mu_j} nearest the origin (zero when mu_E is in the hull of the mu_j)."""
    d = np.stack([mu_expert - m for m in mus])
    k = len(d)
    gram = d @ d.T
    result = minimize(lambda lam: lam @ gram @ lam, np.full(k, 1.0 / k),
                      jac=lambda lam: 2 * gram @ lam, method="SLSQP",
                      bounds=[(0.0, 1.0)] * k,
                      constraints=[{"type": "eq", "fun": lambda lam: lam.sum() - 1.0}])
    lam = np.clip(result.x, 0.0, None)
    return (lam / lam.sum()) @ d
