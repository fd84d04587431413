"""The adversarial loop shared by GAIL, GAIfO and AIRL (one discriminator, one PPO generator).

Each round: PPO collects a rollout under the current learned reward and updates the policy; then
the discriminator D is trained to tell expert inputs (label 1) from generated ones (label 0) with
binary cross-entropy, on as many expert rows as generated ones. The methods differ only in what D
sees and how its logit becomes a reward (``gail``, ``gaifo``, ``airl``).

D overfits quickly, and a saturated D gives the generator no gradient to follow; the settings
that keep it informative, each off by default unless stated:

- ``disc_grad_penalty`` — lambda of a gradient penalty on inputs interpolated between expert and
  generated ones, pushing ``||grad D||`` to 1 (Gulrajani et al. 2017, used for adversarial
  imitation by Kostrikov et al. 2019);
- ``disc_label_smoothing`` — targets ``1 - eps`` and ``eps`` instead of 1 and 0;
- ``disc_replay`` — D also sees generated rows of the last ``disc_replay`` rounds, so it does not
  forget what the generator did before (a replay of past generator samples);
- ``reward_scale`` (``agents.rl``) — divide the reward by the running root mean square of its
  discounted returns.

The reward is computed for a whole rollout at once after it is collected (D does not change while
the generator samples).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch.nn import functional as F

from roadmimic.agents import nets
from roadmimic.agents.api import Task
from roadmimic.agents.ppo import Rollout
from roadmimic.agents.rl import PPOConfig, PPOImitation
from roadmimic.data.transitions import Transitions


@dataclasses.dataclass
class AdversarialConfig(PPOConfig):
    disc_hidden: tuple[int, ...] = (128, 128)
    disc_learning_rate: float = 3e-4
    disc_epochs: int = 2  # passes over each round's generated data
    disc_batch_size: int = 512
    disc_grad_penalty: float = 0.0
    disc_label_smoothing: float = 0.0
    disc_replay: int = 0  # earlier rounds of generated rows D keeps training on
    ent_coef: float = 0.01  # the causal-entropy bonus of Ho & Ermon (2016)


class AdversarialImitation(PPOImitation):
    """Base class: subclasses define ``disc_inputs`` and ``logits`` / ``transition_reward``."""

    Config = AdversarialConfig
    discriminator: torch.nn.Module

    def disc_inputs(self, data: Transitions) -> torch.Tensor:
        raise NotImplementedError

    def logits(self, data: Transitions) -> torch.Tensor:
        """D's logit (log D - log(1 - D)) for each row."""
        return self.discriminator(self.disc_inputs(data))

    def start(self, task: Task) -> None:
        self.expert_data = self.expert_transitions(task)
        self.fit_input_statistics(self.disc_inputs(self.expert_data).numpy())
        self.disc_opt = nets.adam(self.discriminator.parameters(),
                                  lr=self.config.disc_learning_rate)
        self._replay: list[Transitions] = []

    def fit_input_statistics(self, expert_inputs: np.ndarray) -> None:
        """Standardise the discriminator's inputs by the expert data's statistics."""
        self.discriminator.norm.fit(expert_inputs)

    def expert_transitions(self, task: Task) -> Transitions:
        return task.demonstrations()

    def after_rollout(self, task: Task, rollout: Rollout, round_: int) -> dict[str, float]:
        cfg, rng = self.config, task.rng
        generated = rollout.transitions()
        pool = Transitions.concatenate([generated, *self._replay]) if self._replay else generated
        if cfg.disc_replay:
            self._replay = [generated, *self._replay][:cfg.disc_replay]
        expert, eps = self.expert_data, cfg.disc_label_smoothing
        losses, penalties, acc_e, acc_g = [], [], [], []
        for _ in range(cfg.disc_epochs):
            order = rng.permutation(len(pool))
            for start in range(0, len(order), cfg.disc_batch_size):
                gen = pool.take(order[start:start + cfg.disc_batch_size])
                exp = expert.take(rng.integers(0, len(expert), size=len(gen)))
                le, lg = self.logits(exp), self.logits(gen)
                loss = (F.binary_cross_entropy_with_logits(le, torch.full_like(le, 1 - eps))
                        + F.binary_cross_entropy_with_logits(lg, torch.full_like(lg, eps)))
                if cfg.disc_grad_penalty:
                    penalty = self.gradient_penalty(exp, gen, rng)
                    loss = loss + cfg.disc_grad_penalty * penalty
                    penalties.append(penalty.item())
                self.disc_opt.zero_grad()
                loss.backward()
                self.disc_opt.step()
                losses.append(loss.item())
                acc_e.append(float((le > 0).float().mean()))
                acc_g.append(float((lg < 0).float().mean()))
        figures = {"disc_loss": float(np.mean(losses)), "disc_expert_acc": float(np.mean(acc_e)),
                   "disc_generator_acc": float(np.mean(acc_g))}
        if penalties:
            figures["disc_grad_penalty"] = float(np.mean(penalties))
        return figures

    def gradient_penalty(self, expert: Transitions, generated: Transitions,
                         rng: np.random.Generator) -> torch.Tensor:
        """E[(||grad_x D(x)|| - 1)^2] at x between an expert and a generated input."""
        xe, xg = self.disc_inputs(expert), self.disc_inputs(generated)
        mix = torch.as_tensor(rng.random((len(xe), 1)), dtype=torch.float32)
        x = (mix * xe + (1 - mix) * xg).requires_grad_(True)
        out = self.penalised(x)
        (grad,) = torch.autograd.grad(out.sum(), x, create_graph=True)
        return ((grad.norm(dim=1) - 1) ** 2).mean()

    def penalised(self, inputs: torch.Tensor) -> torch.Tensor:
        """The learned part of D's logit as a function of ``disc_inputs`` (the gradient penalty's
        function)."""
        return self.discriminator(inputs)

    def transition_reward(self, data: Transitions) -> torch.Tensor:
        """-log(1 - D) = softplus(logit): positive, high where D believes 'expert'."""
        return F.softplus(self.logits(data))

    def training_reward(self, rollout: Rollout) -> np.ndarray:
        with torch.no_grad():
            return self.transition_reward(rollout.transitions()).numpy().astype(np.float64)

    def _batch(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> Transitions:
        n = len(obs)
        return Transitions(obs=np.asarray(obs, np.float32), actions=np.asarray(actions),
                           next_obs=np.asarray(next_obs, np.float32), done=np.zeros(n, bool),
                           traj=np.arange(n), step=np.zeros(n, np.int64))

    def reward(self, obs, actions, next_obs) -> np.ndarray:
        """The learned reward for a batch of (s, a, s') (the one PPO was trained on)."""
        with torch.no_grad():
            return self.transition_reward(self._batch(
                np.atleast_2d(obs), np.asarray(actions), np.atleast_2d(next_obs))).numpy()

    def modules(self):
        return {"policy": self.policy, "discriminator": self.discriminator}
