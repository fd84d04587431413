"""GAIL — generative adversarial imitation learning (Ho & Ermon 2016).

GAIL matches the learner's occupancy measure rho_pi(s, a) to the expert's. A discriminator
D(s, a) is trained to separate expert pairs from the learner's; the policy is trained by PPO
(with an entropy bonus) on the reward -log(1 - D(s, a)), which rises as its pairs become
indistinguishable from the expert's. Needs demonstrations with actions and env access; no expert
queries. Discrete actions enter D one-hot.
"""

from __future__ import annotations

import numpy as np
import torch

from roadmimic.agents.adversarial import AdversarialImitation
from roadmimic.agents.nets import Discriminator, encode_actions, encoded_action_size
from roadmimic.data.transitions import Transitions


class GAIL(AdversarialImitation):
    name = "gail"
    needs = frozenset({"demonstrations", "env_access"})
    summary = "GAIL: discriminator on (s, a), PPO generator with entropy bonus (Ho & Ermon 2016)"

    def _build(self) -> None:
        super()._build()
        size = int(np.prod(self.observation_space.shape)) + encoded_action_size(self.action_space)
        self.discriminator = Discriminator(size, tuple(self.config.disc_hidden))

    def disc_inputs(self, data: Transitions) -> torch.Tensor:
        return torch.cat([torch.as_tensor(data.obs),
                          encode_actions(data.actions, self.action_space)], dim=-1)
