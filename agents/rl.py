"""The RL inner loop shared by the IRL and adversarial methods: PPO on a learned reward.

``PPOImitation`` trains one policy for every vehicle with PPO (``agents.ppo``) on the method's
``training_reward(rollout)`` instead of the env's reward. Training runs in *rounds*: collect one
rollout from the task's parallel sampler (``workers x envs_per_worker`` envs), score it with the
learned reward, update the policy, then let the method update its reward (a discriminator step, a
feature-matching step). Rounds go on while the task's env-step budget covers a whole rollout, so
a rollout is never cut off by ``BudgetExceeded``.

With ``reward_scale`` the learned reward — and the value of what follows a terminal step with
it — is divided by the running root mean square of the discounted returns seen so far
(``RunningScale``; what SB3's ``VecNormalize`` does with the std), so the critic's targets are of
order 1. A learned reward whose scale grows as it is learned (the weights of a linear reward do)
would otherwise make the critic's loss, and with it the gradient norm PPO clips for critic and
actor together, so large that the actor stops moving. The reward is scaled, never shifted: its
sign is what makes staying on the road worth something.

Optionally the actor starts from behavioural cloning (``bc_epochs`` > 0, with the critic fitted
to the first rollouts before the actor moves, ``value_warmup_rounds``): a declared setting, saved
with the policy and shown on the board, since it uses the expert's actions. ``timing`` splits the
training time into starting the sampler's workers and envs, sampling, reward scoring, policy
update and reward update (``roadmimic perf train``). The policy is SB3's
``ActorCriticPolicy``; its weights are saved as safetensors and it is rebuilt from the config on
load (SB3's zip format is never used).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from roadmimic.agents import nets, ppo, settings
from roadmimic.agents.api import Agent, Task
from roadmimic.agents.ppo import Rollout
from roadmimic.core import seeding

# where training time goes (``timing``; ``roadmimic perf train`` prints the shares)
TIMING_KEYS = ("startup", "sampling", "reward", "policy_update", "reward_update", "warm_start")


@dataclasses.dataclass
class PPOConfig:
    rollout_steps: int = 4096  # agent-steps per PPO rollout, over every env and vehicle
    workers: int = 1  # processes stepping envs (this one included)
    envs_per_worker: int = 1  # envs per process (SUMO: 1, libsumo runs one per process)
    overlap: bool = True  # workers > 1: workers sample the next rollout during the update
    learner_share: float = 0.3  # overlap: the share of each rollout the learner samples itself
    batch_size: int = 512
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True
    net_arch: tuple[int, ...] = (64, 64)
    bc_epochs: int = 0  # behavioural-cloning warm start of the actor (0 = none)
    value_warmup_rounds: int = 0  # rounds that fit only the critic (after a warm start)
    reward_scale: bool = False  # divide the learned reward by the running RMS of its returns

    def __post_init__(self):  # every bound is in agents/settings.py
        settings.check_config(self)


class RunningScale:
    """The root mean square of every value seen so far (``reward_scale``)."""

    def __init__(self):
        self.count, self.sum_of_squares = 0, 0.0

    def update(self, x: np.ndarray) -> float:
        """Take in ``x``; the scale to divide by (1 while nothing non-zero was seen)."""
        self.count += len(x)
        self.sum_of_squares += float(np.square(x).sum())
        rms = float(np.sqrt(self.sum_of_squares / max(self.count, 1)))
        return rms if rms > 1e-8 else 1.0


class PPOImitation(Agent):
    """Base of the methods whose policy is trained by PPO on a learned reward."""

    version = 2  # Adam's fused kernel (nets.adam)
    spends = ("env_steps",)  # PPO rounds go on while the env-step budget covers one

    def __init__(self, config=None, *, seed: int = 0, **settings):
        super().__init__(config, seed=seed, **settings)
        self.policy: ActorCriticPolicy | None = None
        self.timing: dict[str, float] = {}

    # --- the method's part ----------------------------------------------------------------------

    def training_reward(self, rollout: Rollout) -> np.ndarray:
        """The reward PPO maximises for each row of ``rollout``."""
        raise NotImplementedError

    def terminal_value(self, rollout: Rollout) -> np.ndarray | float:
        """The value of the state after each terminal step (a collision, leaving the road), per
        row of ``rollout``; 0 unless the method models what comes after."""
        return 0.0

    def start(self, task: Task) -> None:
        """Prepare the reward (e.g. fit input statistics on the demonstrations)."""

    def after_rollout(self, task: Task, rollout: Rollout, round_: int) -> dict[str, float]:
        """Update the reward from the round's rollout; returns figures to log."""
        return {}

    # --- the loop -------------------------------------------------------------------------------

    def fit(self, task: Task) -> None:
        cfg = self.config
        self._build()
        demos = task.demonstrations()
        self.policy.features_extractor.fit(demos.obs)
        self.start(task)
        generator = torch.Generator().manual_seed(seeding.child_seed(self.seed, 0))
        self.timing = dict.fromkeys(TIMING_KEYS, 0.0)
        if cfg.bc_epochs:
            t0 = time.perf_counter()
            nll = ppo.bc_warm_start(self.policy, self.warm_start_data(task),
                                    epochs=cfg.bc_epochs, batch_size=cfg.batch_size,
                                    learning_rate=1e-3, generator=generator)
            self.timing["warm_start"] = time.perf_counter() - t0
            self.log(round=0, env_steps=0, bc_nll=nll)
        optimizer = nets.adam(self.policy.parameters(), lr=cfg.learning_rate, eps=1e-5)
        settings = ppo.settings_of(cfg)
        t0 = time.perf_counter()
        sampler = task.make_sampler(workers=cfg.workers, envs_per_worker=cfg.envs_per_worker)
        self.timing["startup"] = time.perf_counter() - t0
        limit = task.budget.remaining(task.usage, "env_steps")
        if limit == float("inf"):
            raise ValueError(f"{self.name} trains until its env_steps budget is spent: the task "
                             f"needs one (Budget(env_steps=...))")
        start_usage = task.usage.env_steps
        # a round takes rollout_steps agent-steps plus at most one env step's worth more
        margin = sampler.num_envs * sampler.max_agents
        round_ = 0
        reward_scale = RunningScale()
        self.converged = False  # after_rollout may set it to end training early
        try:
            collector = ppo.RolloutCollector(sampler, self.action_space,
                                             seeding.child_seed(self.seed, 1),
                                             overlap=cfg.overlap, learner_share=cfg.learner_share)

            def another_round() -> bool:
                return (task.usage.env_steps - start_usage + cfg.rollout_steps + margin
                        <= limit)

            while not self.converged and another_round():
                round_ += 1
                t0 = time.perf_counter()
                rollout = collector.collect(self.policy, cfg.rollout_steps,
                                            next_too=another_round)
                t1 = time.perf_counter()
                rewards = np.asarray(self.training_reward(rollout), np.float64)
                terminal_value = self.terminal_value(rollout)
                if cfg.reward_scale:
                    scale = reward_scale.update(ppo.discounted_returns(rollout, rewards,
                                                                       cfg.gamma))
                    rewards, terminal_value = rewards / scale, terminal_value / scale
                t2 = time.perf_counter()
                values, log_prob = ppo.evaluate(self.policy, rollout.obs, rollout.actions)
                log_prob = rollout.old_log_prob(log_prob)
                next_values = ppo.values_of(self.policy, rollout.next_obs)
                adv, returns = ppo.advantages(rollout, rewards, values, next_values,
                                              gamma=cfg.gamma, lam=cfg.gae_lambda,
                                              terminal_value=terminal_value)
                stats = ppo.update(self.policy, optimizer, rollout.obs, rollout.actions,
                                   log_prob, adv, returns, settings, generator,
                                   train_actor=round_ > cfg.value_warmup_rounds)
                t3 = time.perf_counter()
                figures = self.after_rollout(task, rollout, round_)
                t4 = time.perf_counter()
                for key, seconds in zip(("sampling", "reward", "policy_update", "reward_update"),
                                        (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                    self.timing[key] += seconds
                done, collector.finished_returns = collector.finished_returns, []
                self.log(round=round_, env_steps=task.usage.env_steps,
                         episode_return=float(np.mean(done)) if done else float("nan"),
                         learned_reward=float(rewards.mean()), **stats, **figures)
            collector.finish()
        finally:
            sampler.close()
        self.extra["timing"] = dict(self.timing)

    def sampling_only(self, task: Task, agent_steps: int) -> tuple[int, float]:
        """Sample ``agent_steps`` with this method's untrained policy through the same sampler
        and collector as ``fit``, learning nothing: (agent-steps taken, seconds). What training
        would run at if learning cost nothing (``roadmimic perf train``)."""
        cfg = self.config
        self.observation_space, self.action_space = task.observation_space, task.action_space
        self._build()
        self.policy.features_extractor.fit(task.demonstrations().obs)
        sampler = task.make_sampler(workers=cfg.workers, envs_per_worker=cfg.envs_per_worker)
        try:
            collector = ppo.RolloutCollector(sampler, self.action_space, self.seed)
            start = time.perf_counter()
            # collect() finishes its last env step: keep that step inside the task's budget
            rollout = collector.collect(self.policy, max(
                agent_steps - sampler.num_envs * sampler.max_agents, 1))
            return len(rollout), time.perf_counter() - start
        finally:
            sampler.close()

    def warm_start_data(self, task: Task):
        """The (state, action) pairs the actor is cloned on: the demonstrations."""
        return task.demonstrations()

    # --- acting and persistence -----------------------------------------------------------------

    def act(self, observations, deterministic: bool = True):
        agents = list(observations)
        if not agents:
            return {}
        obs = np.stack([np.asarray(observations[a], np.float32) for a in agents])
        actions = ppo.clip_to_space(
            ppo.sample_actions(self.policy, obs, deterministic, self._act_generator),
            self.action_space)
        return {a: actions[i] for i, a in enumerate(agents)}

    def reset(self) -> None:
        self._act_generator = torch.Generator().manual_seed(self.seed)

    def _build(self) -> None:
        self.policy = ppo.make_policy(self.observation_space, self.action_space,
                                      tuple(self.config.net_arch))
        self.reset()

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"policy": self.policy}
