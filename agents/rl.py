"""The RL inner loop shared by IRL, AIRL, GAIL and GAIfO: SB3 PPO on a learned reward.

``PPOImitation`` runs PPO (stable-baselines3) over the task's envs as slot VecEnvs
(``agents.vec``), with the env's reward replaced by the method's ``reward(obs, actions, next_obs)``.
Training proceeds in *rounds*: one PPO rollout + update, then the method updates its reward
(discriminator step, feature-matching step). Rounds continue while the env-step budget (the
smaller of ``env_steps`` and the task budget) covers a whole rollout, so PPO is never cut off
mid-rollout by ``BudgetExceeded``. The policy is SB3's ``ActorCriticPolicy``; its weights are saved
as safetensors and rebuilt from the config on load (SB3's zip format is never used).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from roadmimic.agents.api import Agent, Task
from roadmimic.agents.vec import LearnedReward, SlotVecEnv, make_ppo, policy_actions


@dataclasses.dataclass
class PPOConfig:
    env_steps: int = 200_000  # agent-steps of RL in all (the task budget may lower it)
    rollout_steps: int = 2048  # agent-step slots per PPO rollout (split over the slots)
    n_envs: int = 1  # envs stepped side by side (SUMO allows one per process)
    batch_size: int = 256
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    net_arch: tuple[int, ...] = (64, 64)


class PPOImitation(Agent):
    """Base of the methods whose policy is trained by PPO on a learned reward."""

    def __init__(self, config=None, *, seed: int = 0, **settings):
        super().__init__(config, seed=seed, **settings)
        self.policy: ActorCriticPolicy | None = None

    # --- the method's part ----------------------------------------------------------------------

    def training_reward(self, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray
                        ) -> np.ndarray:
        """The reward PPO maximises for a batch of (s, a, s'), as a numpy array."""
        raise NotImplementedError

    def start(self, task: Task) -> None:
        """Prepare the reward (e.g. fit input statistics on the demonstrations)."""

    def after_rollout(self, task: Task, generated: Any, round_: int) -> dict[str, float]:
        """Update the reward from the round's generated transitions; returns figures to log."""
        return {}

    # --- the loop -------------------------------------------------------------------------------

    def fit(self, task: Task) -> None:
        cfg = self.config
        self.start(task)
        envs = [task.make_env() for _ in range(cfg.n_envs)]
        slots = SlotVecEnv(envs, seed=int(task.rng.integers(2**31 - 1)))
        venv = LearnedReward(slots, self.training_reward)
        n_steps = max(8, cfg.rollout_steps // slots.num_envs)
        ppo = make_ppo(venv, slots, seed=self.seed, n_steps=n_steps,
                       batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                       learning_rate=cfg.learning_rate, gamma=cfg.gamma,
                       gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef,
                       net_arch=tuple(cfg.net_arch))
        self.policy = ppo.policy
        per_round = n_steps * slots.num_envs  # the most agent-steps one rollout can take
        limit = min(cfg.env_steps, task.budget.remaining(task.usage, "env_steps"))
        start_usage = task.usage.env_steps
        round_ = 0
        self.converged = False  # after_rollout may set it to end training early
        try:
            while (not self.converged
                   and task.usage.env_steps - start_usage + per_round <= limit):
                round_ += 1
                ppo.learn(n_steps * slots.num_envs, reset_num_timesteps=round_ == 1)
                figures = self.after_rollout(task, venv.take(), round_)
                self.log(round=round_, env_steps=task.usage.env_steps,
                         episode_return=self._mean_return(slots), **figures)
        finally:
            venv.close()

    @staticmethod
    def _mean_return(slots: SlotVecEnv) -> float:
        """Mean env (not learned) return of the vehicles that ended since the last call."""
        done, slots.finished_returns = slots.finished_returns, []
        return float(np.mean(done)) if done else float("nan")

    # --- acting and persistence -----------------------------------------------------------------

    def act(self, observations, deterministic: bool = True):
        agents = list(observations)
        if not agents:
            return {}
        obs = np.stack([np.asarray(observations[a], np.float32) for a in agents])
        actions = policy_actions(self.policy, obs, deterministic)
        return {a: actions[i] for i, a in enumerate(agents)}

    def reset(self) -> None:
        torch.manual_seed(self.seed)  # SB3 samples with torch's global generator

    def _build(self) -> None:
        self.policy = ActorCriticPolicy(self.observation_space, self.action_space,
                                        lr_schedule=lambda _: 0.0,
                                        net_arch=list(self.config.net_arch),
                                        activation_fn=torch.nn.Tanh)
        self.policy.set_training_mode(False)

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"policy": self.policy}
