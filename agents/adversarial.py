"""The adversarial loop shared by GAIL, GAIfO and AIRL (one discriminator, one PPO generator).

Each round: PPO collects a rollout under the current learned reward and updates the policy; then
the discriminator D is trained to tell expert inputs (label 1) from the rollout's (label 0) with
binary cross-entropy, on as many expert rows as generated ones. The methods differ only in what D
sees and how its logit becomes a reward (``gail``, ``gaifo``, ``airl``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch.nn import functional as F

from roadmimic.agents.api import Task
from roadmimic.agents.data.transitions import Transitions
from roadmimic.agents.rl import PPOConfig, PPOImitation


@dataclasses.dataclass
class AdversarialConfig(PPOConfig):
    disc_hidden: tuple[int, ...] = (128, 128)
    disc_learning_rate: float = 3e-4
    disc_epochs: int = 2  # passes over each round's generated data
    disc_batch_size: int = 256
    ent_coef: float = 0.01  # the causal-entropy bonus of Ho & Ermon (2016)


class AdversarialImitation(PPOImitation):
    """Base class: subclasses define ``disc_inputs`` and ``logits`` / ``training_reward``."""

    Config = AdversarialConfig
    discriminator: torch.nn.Module

    def disc_inputs(self, data: Transitions) -> torch.Tensor:
        raise NotImplementedError

    def logits(self, data: Transitions) -> torch.Tensor:
        """D's logit (log D - log(1 - D)) for each row."""
        return self.discriminator(self.disc_inputs(data))

    def start(self, task: Task) -> None:
        self.expert_data = self.expert_transitions(task)
        self._build()
        self.fit_input_statistics(self.disc_inputs(self.expert_data).numpy())
        self.disc_opt = torch.optim.Adam(self.discriminator.parameters(),
                                         lr=self.config.disc_learning_rate)

    def fit_input_statistics(self, expert_inputs: np.ndarray) -> None:
        """Standardise the discriminator's inputs by the expert data's statistics."""
        self.discriminator.norm.fit(expert_inputs)

    def expert_transitions(self, task: Task) -> Transitions:
        return task.demonstrations()

    def after_rollout(self, task: Task, generated: Transitions, round_: int) -> dict[str, float]:
        cfg, rng = self.config, task.rng
        expert = self.expert_data
        losses, acc_e, acc_g = [], [], []
        for _ in range(cfg.disc_epochs):
            order = rng.permutation(len(generated))
            for start in range(0, len(order), cfg.disc_batch_size):
                gen = generated.take(order[start:start + cfg.disc_batch_size])
                exp = expert.take(rng.integers(0, len(expert), size=len(gen)))
                le, lg = self.logits(exp), self.logits(gen)
                loss = (F.binary_cross_entropy_with_logits(le, torch.ones_like(le))
                        + F.binary_cross_entropy_with_logits(lg, torch.zeros_like(lg)))
                self.disc_opt.zero_grad()
                loss.backward()
                self.disc_opt.step()
                losses.append(loss.item())
                acc_e.append(float((le > 0).float().mean()))
                acc_g.append(float((lg < 0).float().mean()))
        return {"disc_loss": float(np.mean(losses)), "disc_expert_acc": float(np.mean(acc_e)),
                "disc_generator_acc": float(np.mean(acc_g))}

    def _batch(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray,
               done: np.ndarray | None = None) -> Transitions:
        n = len(obs)
        return Transitions(obs=np.asarray(obs, np.float32), actions=np.asarray(actions),
                           next_obs=np.asarray(next_obs, np.float32),
                           done=np.zeros(n, bool) if done is None else done,
                           traj=np.arange(n), step=np.zeros(n, np.int64))

    def training_reward(self, obs, actions, next_obs) -> np.ndarray:
        """-log(1 - D) = softplus(logit): positive, high where D believes 'expert'."""
        with torch.no_grad():
            return F.softplus(self.logits(self._batch(obs, actions, next_obs))).numpy()

    def reward(self, obs, actions, next_obs) -> np.ndarray:
        """The learned reward for a batch of (s, a, s') (the one PPO was trained on)."""
        return self.training_reward(np.atleast_2d(obs), np.asarray(actions),
                                    np.atleast_2d(next_obs))

    def modules(self):
        return {"policy": self.policy, "discriminator": self.discriminator}
