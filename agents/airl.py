"""AIRL — adversarial inverse reinforcement learning (Fu, Luo & Levine 2018).

The discriminator has the structure D = exp(f) / (exp(f) + pi(a|s)) with
f(s, a, s') = g(s) + gamma * h(s') - h(s): g is the reward (state-only, the "disentangled" form
that transfers across dynamics) and h a potential that absorbs shaping. Its logit is
f - log pi(a|s). The paper's generator reward is that logit (log D - log(1 - D)); it is often
negative, and with episodes that end (a pole falls, a car crashes) a negative per-step reward pays
the policy to end them early — the termination bias of Kostrikov et al. (2019). The default
``reward_form: softplus`` uses -log(1 - D) = softplus(logit) instead, positive like GAIL's;
``logit`` gives the paper's form.
After training, ``reward(obs, action, next_obs)`` returns f — the learned, shaped reward — and
``state_reward(obs)`` the unshaped g.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch.nn import functional as F

from roadmimic.agents.adversarial import AdversarialConfig, AdversarialImitation
from roadmimic.agents.nets import Discriminator
from roadmimic.agents.ppo import action_tensor
from roadmimic.data.transitions import Transitions


@dataclasses.dataclass
class AIRLConfig(AdversarialConfig):
    ent_coef: float = 0.0  # the -log pi term in the reward already is the entropy bonus
    reward_form: str = "softplus"  # softplus: -log(1 - D); logit: log D - log(1 - D)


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

    def disc_inputs(self, data: Transitions) -> torch.Tensor:
        """(s, s'): what f reads (the gradient penalty interpolates these)."""
        return torch.cat([torch.as_tensor(data.obs), torch.as_tensor(data.next_obs)], dim=-1)

    def fit_input_statistics(self, expert_inputs: np.ndarray) -> None:
        states = expert_inputs[:, :expert_inputs.shape[1] // 2]
        self.g.norm.fit(states)  # g and h both read states
        self.h.norm.fit(states)

    def penalised(self, inputs: torch.Tensor) -> torch.Tensor:
        obs, nxt = torch.chunk(inputs, 2, dim=-1)
        return self.g(obs) + self.config.gamma * self.h(nxt) - self.h(obs)

    def shaped_reward(self, data: Transitions) -> torch.Tensor:
        """f(s, a, s') = g(s) + gamma * (1 - done) * h(s') - h(s)."""
        obs, nxt = torch.as_tensor(data.obs), torch.as_tensor(data.next_obs)
        alive = 1.0 - torch.as_tensor(data.done, dtype=torch.float32)
        return self.g(obs) + self.config.gamma * alive * self.h(nxt) - self.h(obs)

    def logits(self, data: Transitions) -> torch.Tensor:
        with torch.no_grad():
            _, log_pi, _ = self.policy.evaluate_actions(torch.as_tensor(data.obs),
                                                        action_tensor(data.actions))
        return self.shaped_reward(data) - log_pi

    def transition_reward(self, data: Transitions) -> torch.Tensor:
        logit = self.logits(data)
        return F.softplus(logit) if self.config.reward_form == "softplus" else logit

    def reward(self, obs, actions, next_obs) -> np.ndarray:
        with torch.no_grad():
            return self.shaped_reward(self._batch(np.atleast_2d(obs), np.asarray(actions),
                                                  np.atleast_2d(next_obs))).numpy()

    def state_reward(self, obs) -> np.ndarray:
        with torch.no_grad():
            return self.g(torch.as_tensor(np.atleast_2d(obs), dtype=torch.float32)).numpy()

    def modules(self):
        return {"policy": self.policy, "g": self.g, "h": self.h}
