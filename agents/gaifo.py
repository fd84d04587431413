"""GAIfO — generative adversarial imitation from observation (Torabi, Warnell & Stone 2018).

Like GAIL, but the discriminator sees state transitions (s, s') instead of (s, a), so the method
imitates from observations alone: the expert's actions are never used. ``expert_transitions``
strips them from the demonstrations before anything else sees the data (a test checks that
scrambling the demonstrated actions leaves training unchanged).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from roadmimic.agents.adversarial import AdversarialConfig, AdversarialImitation
from roadmimic.agents.api import Task
from roadmimic.agents.nets import Discriminator
from roadmimic.agents.settings import SettingsError
from roadmimic.core.userinput import Problem
from roadmimic.data.transitions import Transitions


@dataclasses.dataclass
class GAIfOConfig(AdversarialConfig):
    def __post_init__(self):
        super().__post_init__()
        if self.bc_epochs:
            raise SettingsError(Problem(
                "bc_epochs must be 0: GAIfO imitates from observations alone, and a "
                "behavioural-cloning warm start would use the expert's actions", "bc_epochs"))


class GAIfO(AdversarialImitation):
    name = "gaifo"
    needs = frozenset({"demonstrations", "env_access"})
    summary = "GAIfO: discriminator on (s, s'), no expert actions used (Torabi et al. 2018)"
    Config = GAIfOConfig

    def expert_transitions(self, task: Task) -> Transitions:
        demos = task.demonstrations()  # observations only, from here on:
        return dataclasses.replace(demos, actions=np.full(len(demos), np.nan))

    def _build(self) -> None:
        super()._build()
        size = 2 * int(np.prod(self.observation_space.shape))
        self.discriminator = Discriminator(size, tuple(self.config.disc_hidden))

    def disc_inputs(self, data: Transitions) -> torch.Tensor:
        return torch.cat([torch.as_tensor(data.obs), torch.as_tensor(data.next_obs)], dim=-1)
