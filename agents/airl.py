"""AIRL — adversarial inverse reinforcement learning (Fu, Luo & Levine 2018).

The discriminator has the structure D = exp(f) / (exp(f) + pi(a|s)) with
f(s, a, s') = g(s) + gamma * h(s') - h(s): g is the reward (state-only, the "disentangled" form
that transfers across dynamics) and h a potential that absorbs shaping. Its logit is
f - log pi(a|s), which is also the generator's reward (an entropy-regularised RL objective).
After training, ``reward(obs, action, next_obs)`` returns f — the learned, shaped reward — and
``state_reward(obs)`` the unshaped g.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from agents.adversarial import AdversarialConfig, AdversarialImitation
from agents.data import Transitions
from agents.nets import Discriminator


@dataclasses.dataclass
class AIRLConfig(AdversarialConfig):
    ent_coef: float = 0.0  # the -log pi term in the reward already is the entropy bonus


class AIRL(AdversarialImitation):
    name = "airl"
    needs = frozenset({"demonstrations", "env_access"})
    summary = "AIRL: shaped reward g(s) + gamma h(s') - h(s) as discriminator (Fu et al. 2018)"
    Config = AIRLConfig

    def _build(self) -> None:
        super()._build()
        size = int(np.prod(self.observation_space.shape))
        self.g = Discriminator(size, tuple(self.config.disc_hidden))
        self.h = Discriminator(size, tuple(self.config.disc_hidden))
        self.discriminator = torch.nn.ModuleDict({"g": self.g, "h": self.h})
        self.discriminator.norm = self.g.norm  # fitted on expert states in start()

    def disc_inputs(self, data: Transitions) -> torch.Tensor:
        return torch.as_tensor(data.obs)

    def start(self, task) -> None:
        super().start(task)
        self.h.norm.load_state_dict(self.g.norm.state_dict())

    def shaped_reward(self, data: Transitions) -> torch.Tensor:
        """f(s, a, s') = g(s) + gamma * (1 - done) * h(s') - h(s)."""
        obs, nxt = torch.as_tensor(data.obs), torch.as_tensor(data.next_obs)
        alive = 1.0 - torch.as_tensor(data.done, dtype=torch.float32)
        return self.g(obs) + self.config.gamma * alive * self.h(nxt) - self.h(obs)

    def logits(self, data: Transitions) -> torch.Tensor:
        actions = torch.as_tensor(np.asarray(data.actions))
        with torch.no_grad():
            _, log_pi, _ = self.policy.evaluate_actions(torch.as_tensor(data.obs), actions)
        return self.shaped_reward(data) - log_pi

    def training_reward(self, obs, actions, next_obs) -> np.ndarray:
        with torch.no_grad():
            return self.logits(self._batch(obs, actions, next_obs)).numpy()

    def reward(self, obs, actions, next_obs) -> np.ndarray:
        with torch.no_grad():
            return self.shaped_reward(self._batch(np.atleast_2d(obs), np.asarray(actions),
                                                  np.atleast_2d(next_obs))).numpy()

    def state_reward(self, obs) -> np.ndarray:
        with torch.no_grad():
            return self.g(torch.as_tensor(np.atleast_2d(obs), dtype=torch.float32)).numpy()

    def modules(self):
        return {"policy": self.policy, "g": self.g, "h": self.h}
