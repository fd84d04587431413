"""PPO for one policy shared by many vehicles that come and go (Schulman et al. 2017).

The policy is stable-baselines3's ``ActorCriticPolicy`` (its networks, distributions and
``evaluate_actions``), with the observation standardised by fixed statistics of the expert
demonstrations (``StandardisedFeatures``). Rollouts, advantages and the clipped-surrogate update
are written out here because the usual one-env-one-slot buffer does not fit traffic:

- **Trajectories, not slots.** A rollout is every live vehicle's transitions, in step order, from
  a ``Sampler`` (``data.sampler``). Each row knows its vehicle's trajectory and the row of
  that vehicle's next step (``successor``), so nothing is stored for absent vehicles and a vehicle
  that appears mid-rollout starts a fresh trajectory.
- **Bootstrapping where the data ends.** GAE (Schulman et al. 2016) runs backwards along each
  trajectory. A vehicle still driving when the rollout ends, or truncated at the horizon, is
  bootstrapped with ``V(s')`` — the horizon is a time limit, not a terminal state (Pardo et al.
  2018); one that terminated (a collision, leaving the road) gets the method's terminal value
  (0 unless it says otherwise). A vehicle that arrived at the end of the map leaves the data the
  same way a truncated one does: it is bootstrapped.
- **Batched acting.** Actions are sampled from the actor's logits (or Gaussian mean) in one pass
  for every live vehicle, with a seeded ``torch.Generator``; values and log-probabilities are
  computed for the whole rollout at once afterwards — the policy does not change in between.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    CategoricalDistribution,
    DiagGaussianDistribution,
    MultiCategoricalDistribution,
)
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch.nn import functional as F

from roadmimic.agents import nets
from roadmimic.data.sampler import Sampler
from roadmimic.data.transitions import Transitions


class StandardisedFeatures(BaseFeaturesExtractor):
    """Flattened observations standardised by fixed statistics (buffers, saved with the policy)."""

    def __init__(self, observation_space: spaces.Box):
        size = int(np.prod(observation_space.shape))
        super().__init__(observation_space, features_dim=size)
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    def fit(self, obs: np.ndarray) -> None:
        x = torch.as_tensor(np.asarray(obs, np.float32).reshape(len(obs), -1))
        self.mean.copy_(x.mean(0))
        self.std.copy_(x.std(0).clamp_min(1e-3) if len(x) > 1 else torch.ones_like(self.std))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs.flatten(1) - self.mean) / self.std


def make_policy(observation_space: spaces.Space, action_space: spaces.Space,
                net_arch: tuple[int, ...]) -> ActorCriticPolicy:
    """SB3's actor-critic MLP (separate actor and critic of ``net_arch``, tanh, orthogonal init),
    behind ``StandardisedFeatures``."""
    nets.check_parameters([int(np.prod(observation_space.shape)), *net_arch], "net_arch")
    policy = ActorCriticPolicy(observation_space, action_space, lr_schedule=lambda _: 0.0,
                               net_arch=list(net_arch), activation_fn=torch.nn.Tanh,
                               features_extractor_class=StandardisedFeatures)
    policy.set_training_mode(False)
    return policy


def sample_actions(policy: ActorCriticPolicy, obs: np.ndarray, deterministic: bool,
                   generator: torch.Generator | None = None) -> np.ndarray:
    """Actions for a batch of observations: the mode when ``deterministic``, else a draw (with
    ``generator``) from the same distribution ``evaluate_actions`` scores. Box actions are
    returned unclipped (their log-probability is of the raw draw); clip them to act."""
    with torch.no_grad():
        x = torch.as_tensor(np.asarray(obs, np.float32))
        features = policy.extract_features(x, policy.pi_features_extractor)
        out = policy.action_net(policy.mlp_extractor.forward_actor(features))
        dims = _categories(policy)
        if dims is None:
            if deterministic:
                return out.numpy()
            noise = torch.randn(out.shape, generator=generator)
            return (out + noise * policy.log_std.exp()).numpy()
        if not deterministic:  # Gumbel-max: argmax of logits + Gumbel noise is a softmax draw
            u = torch.rand(out.shape, generator=generator).clamp_(1e-12, 1.0)
            out = out - torch.log(-torch.log(u))
        return _picks(out.numpy(), dims, isinstance(policy.action_dist, CategoricalDistribution))


def _categories(policy: ActorCriticPolicy) -> list[int] | None:
    """Categories per action component (discrete spaces), or None for a Gaussian policy."""
    dist = policy.action_dist
    if isinstance(dist, DiagGaussianDistribution):
        return None
    if isinstance(dist, MultiCategoricalDistribution):
        return list(dist.action_dims)
    if isinstance(dist, CategoricalDistribution):
        return [dist.action_dim]
    raise ValueError(f"unsupported action distribution {type(dist).__name__}")


def _picks(scores: np.ndarray, dims: list[int], scalar: bool) -> np.ndarray:
    """The best category of each component; a Discrete space's actions are ``scalar``."""
    bounds = np.cumsum([0, *dims])
    picks = np.stack([scores[:, lo:hi].argmax(-1) for lo, hi in zip(bounds[:-1], bounds[1:])],
                     -1).astype(np.int64)
    return picks[:, 0] if scalar else picks


class Actor:
    """A frozen numpy copy of the policy's actor for sampling during a rollout.

    With a few vehicles per step, torch's per-call overhead costs more than the arithmetic of a
    small MLP; the rollout's policy does not change, so its weights are copied once and the
    forward pass (standardise, tanh layers, action head) runs in numpy, with the caller's numpy
    generator for the noise. It holds arrays only, so it pickles to the sampler's workers
    (``Sampler.collect``). The distribution is the policy's: ``evaluate_actions`` scores the
    draws.
    """

    def __init__(self, policy: ActorCriticPolicy, action_space: spaces.Space):
        def weights(module):
            return (module.weight.detach().numpy().T.copy(), module.bias.detach().numpy().copy())

        extractor = policy.pi_features_extractor
        self.mean = extractor.mean.numpy().copy()
        self.std = extractor.std.numpy().copy()
        layers = list(policy.mlp_extractor.policy_net)
        if not all(isinstance(m, (torch.nn.Linear, torch.nn.Tanh)) for m in layers):
            raise ValueError("Actor copies Linear/Tanh actors only")
        self.hidden = [weights(m) for m in layers if isinstance(m, torch.nn.Linear)]
        self.head = weights(policy.action_net)
        self.dims = _categories(policy)
        self.scalar = isinstance(policy.action_dist, CategoricalDistribution)
        self.log_std = None if self.dims else policy.log_std.detach().numpy().copy()
        self.action_space = action_space

    def _forward(self, obs: np.ndarray) -> np.ndarray:
        """The action head's output: logits, or the Gaussian's mean."""
        h = (np.asarray(obs, np.float32).reshape(len(obs), -1) - self.mean) / self.std
        for w, b in self.hidden:
            h = np.tanh(h @ w + b)
        return h @ self.head[0] + self.head[1]

    def __call__(self, obs: np.ndarray, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(sampled, executed): the draws, and the actions the env takes (clipped to the space)."""
        out = self._forward(obs)
        if self.dims is None:
            sampled = (out + rng.standard_normal(out.shape, np.float32)
                       * np.exp(self.log_std)).astype(np.float32)
        else:
            u = np.clip(rng.random(out.shape, np.float32), 1e-12, 1.0)
            sampled = _picks(out - np.log(-np.log(u)), self.dims, self.scalar)
        return sampled, clip_to_space(sampled, self.action_space)

    def log_prob(self, obs: np.ndarray, sampled: np.ndarray) -> np.ndarray:
        """Each draw's log-probability, as ``evaluate_actions`` would give it; for a whole
        rollout at once, after it (off the per-step path)."""
        out = self._forward(obs).astype(np.float64)
        if self.dims is None:
            z = (sampled - out) / np.exp(self.log_std)
            return (-0.5 * z * z - self.log_std - 0.5 * np.log(2 * np.pi)).sum(-1).astype(
                np.float32)
        picks = np.asarray(sampled).reshape(len(out), -1)
        log_prob = np.zeros(len(out))
        bounds = np.cumsum([0, *self.dims])
        for c, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
            logits = out[:, lo:hi]
            top = logits.max(-1, keepdims=True)
            norm = top[:, 0] + np.log(np.exp(logits - top).sum(-1))
            log_prob += logits[np.arange(len(out)), picks[:, c]] - norm
        return log_prob.astype(np.float32)


def clip_to_space(actions: np.ndarray, space: spaces.Space) -> np.ndarray:
    if isinstance(space, spaces.Box):
        return np.clip(actions, space.low, space.high).astype(np.float32)
    return actions


@dataclasses.dataclass
class Rollout:
    """One rollout's rows, in step order (see the module docstring)."""

    obs: np.ndarray  # (N, d) float32
    actions: np.ndarray  # (N, ...) as sampled (Box: unclipped)
    executed: np.ndarray  # (N, ...) as the env executed them (Box: clipped to the space)
    next_obs: np.ndarray  # (N, d): the observation after the step (the final one at an end)
    env_reward: np.ndarray  # (N,) the env's own reward (for logging only)
    terminated: np.ndarray  # (N,) bool: no successor state
    truncated: np.ndarray  # (N,) bool: ended at the horizon
    failed: np.ndarray  # (N,) bool: ended by a collision or leaving the road
    successor: np.ndarray  # (N,) int64: row of the vehicle's next step here, or -1
    traj: np.ndarray  # (N,) int64: trajectory id, stable across rollouts
    step: np.ndarray  # (N,) int64: the vehicle's age at this row
    log_prob: np.ndarray | None = None  # (N,) the acting policy's log-probability of the draw
    stale: np.ndarray | None = None  # (N,) bool: drawn by the policy before the last update

    def __len__(self) -> int:
        return len(self.obs)

    def old_log_prob(self, current: np.ndarray) -> np.ndarray:
        """PPO's denominator: the current policy's log-probability (``current``) where it drew
        the row, the acting policy's where an earlier one did (``stale``)."""
        if self.stale is None or not self.stale.any():
            return current
        return np.where(self.stale, self.log_prob, current).astype(current.dtype)

    def transitions(self) -> Transitions:
        """The rows as ``Transitions`` (executed actions, ``done`` = terminated), for rewards and
        discriminators."""
        return Transitions(obs=self.obs, actions=self.executed, next_obs=self.next_obs,
                           done=self.terminated.copy(), traj=self.traj, step=self.step)


class RolloutCollector:
    """Drives a ``Sampler`` with a policy; each vehicle's trajectory continues across rollouts.
    The action noise is one stream per sampler process, started from ``seed``.

    With ``overlap`` (and more than one worker) the workers collect the next rollout's share
    while the learner updates the policy: when ``next_too()`` says another rollout follows,
    ``collect`` starts them with the policy it was given, so their rows of the next rollout are
    one update old (``stale``) and PPO weighs them by the policy that drew them
    (``Rollout.old_log_prob``). The learner then collects ``learner_share`` of each rollout
    itself, after its update, so neither side waits: on two cores sampling takes about 70% of
    the learner's time (``roadmimic perf train``), hence the default 0.3. Without ``overlap``
    every rollout is on-policy, in equal shares.
    """

    def __init__(self, sampler: Sampler, action_space: spaces.Space, seed: int, *,
                 overlap: bool = False, learner_share: float = 0.3):
        self.sampler = sampler
        self.action_space = action_space
        self.seed = int(seed)
        self.overlap = overlap and sampler.workers > 1
        self.learner_share = learner_share
        sampler.reset()
        self.finished_returns: list[float] = []  # env return of each vehicle that ended
        self._started = False  # the workers are collecting the next rollout's share

    def collect(self, policy: ActorCriticPolicy, agent_steps: int, *,
                next_too: Callable[[], bool] = lambda: False) -> Rollout:
        """At least ``agent_steps`` rows (whole env steps per worker). With ``overlap``, if
        ``next_too()`` says so once this rollout's rows are counted, the workers start on the
        next rollout before this returns."""
        actor = Actor(policy, self.action_space)
        if not self.overlap:
            rows = self.sampler.collect(actor, agent_steps, self.seed)
            self.finished_returns += rows.finished_returns
            return Rollout(**rows.arrays)
        local_rows = max(int(round(agent_steps * self.learner_share)), 1)
        remote_rows = -(-(agent_steps - local_rows) // (self.sampler.workers - 1))
        fresh = not self._started
        if fresh:  # the first rollout: the workers start now, with this policy
            self.sampler.start_remote(actor, remote_rows, self.seed)
        local = self.sampler.collect_local(actor, local_rows, self.seed)
        remote = self.sampler.gather_remote()
        self._started = next_too()
        if self._started:
            self.sampler.start_remote(actor, remote_rows, self.seed)
        rows = self.sampler.join(local, remote)
        self.finished_returns += rows.finished_returns
        stale = np.zeros(len(rows.arrays["obs"]), bool)
        stale[len(local.arrays["obs"]):] = not fresh
        return Rollout(stale=stale, **rows.arrays)

    def finish(self) -> None:
        """Wait for what the workers were still collecting (training ended early): those steps
        were taken, so the sampler counts them, and nothing learns from them."""
        if self._started:
            self._started = False
            self.sampler.gather_remote()


def advantages(rollout: Rollout, rewards: np.ndarray, values: np.ndarray,
               next_values: np.ndarray, *, gamma: float, lam: float,
               terminal_value: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """GAE(gamma, lambda) along each trajectory; returns (advantages, value targets).

    ``next_values`` is V(s') of every row; it bootstraps rows without a successor in the rollout
    unless they terminated, which take ``terminal_value`` instead.
    """
    bootstrap = np.where(rollout.terminated, terminal_value, next_values)
    delta = rewards + gamma * bootstrap - values
    adv = np.zeros(len(rollout))
    succ = rollout.successor
    # successors are later rows: one backward pass gives each row its successor's advantage
    for i in range(len(rollout) - 1, -1, -1):
        j = succ[i]
        adv[i] = delta[i] + (gamma * lam * adv[j] if j >= 0 else 0.0)
    return adv, adv + values


def discounted_returns(rollout: Rollout, rewards: np.ndarray, gamma: float) -> np.ndarray:
    """sum_k gamma^k r_{t+k} along each trajectory, up to where it ends in the rollout (no
    bootstrap): the returns whose scale ``reward_scale`` divides by. GAE with lambda = 1 and
    no values is exactly that sum."""
    zeros = np.zeros(len(rollout))
    return advantages(rollout, np.asarray(rewards, np.float64), zeros, zeros, gamma=gamma,
                      lam=1.0)[0]


@dataclasses.dataclass
class PPOSettings:
    n_epochs: int
    batch_size: int
    learning_rate: float
    clip_range: float
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    normalize_advantage: bool


def evaluate(policy: ActorCriticPolicy, obs: np.ndarray, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """(V(s), log pi(a|s)) for a batch, without gradients."""
    with torch.no_grad():
        values, log_prob, _ = policy.evaluate_actions(torch.as_tensor(obs),
                                                      action_tensor(actions))
    return values.flatten().numpy(), log_prob.numpy()


def values_of(policy: ActorCriticPolicy, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return policy.predict_values(torch.as_tensor(obs)).flatten().numpy()


def action_tensor(actions: np.ndarray) -> torch.Tensor:
    """Actions as ``evaluate_actions`` takes them: long for discrete spaces, float for Box."""
    a = torch.as_tensor(np.asarray(actions))
    return a.float() if a.dtype.is_floating_point else a.long()


def update(policy: ActorCriticPolicy, optimizer: torch.optim.Optimizer, obs: np.ndarray,
           actions: np.ndarray, old_log_prob: np.ndarray, adv: np.ndarray, returns: np.ndarray,
           cfg: PPOSettings, generator: torch.Generator, *, train_actor: bool = True
           ) -> dict[str, float]:
    """The clipped-surrogate PPO update (SB3's loss: clipped ratio, MSE value loss, entropy
    bonus, global gradient-norm clipping), ``n_epochs`` passes in shuffled minibatches. Without
    ``train_actor`` only the critic learns (after a warm start, so that the first advantages are
    not those of a random critic)."""
    policy.set_training_mode(True)
    x, a = torch.as_tensor(obs), action_tensor(actions)
    logp0, adv_t = torch.as_tensor(old_log_prob), torch.as_tensor(adv, dtype=torch.float32)
    ret = torch.as_tensor(returns, dtype=torch.float32)
    stats: dict[str, list[float]] = {"policy_loss": [], "value_loss": [], "entropy": [],
                                     "clip_fraction": [], "approx_kl": []}
    n = len(x)
    for _ in range(cfg.n_epochs):
        order = torch.randperm(n, generator=generator)
        for start in range(0, n, cfg.batch_size):
            mb = order[start:start + cfg.batch_size]
            values, log_prob, entropy = policy.evaluate_actions(x[mb], a[mb])
            values = values.flatten()
            mb_adv = adv_t[mb]
            if cfg.normalize_advantage and len(mb) > 1:
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
            log_ratio = log_prob - logp0[mb]
            ratio = log_ratio.exp()
            surrogate = torch.min(mb_adv * ratio,
                                  mb_adv * ratio.clamp(1 - cfg.clip_range, 1 + cfg.clip_range))
            policy_loss = -surrogate.mean()
            value_loss = F.mse_loss(values, ret[mb])
            entropy_mean = entropy.mean()
            loss = cfg.vf_coef * value_loss
            if train_actor:
                loss = loss + policy_loss - cfg.ent_coef * entropy_mean
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                stats["policy_loss"].append(policy_loss.item())
                stats["value_loss"].append(value_loss.item())
                stats["entropy"].append(entropy_mean.item())
                stats["clip_fraction"].append(
                    ((ratio - 1).abs() > cfg.clip_range).float().mean().item())
                stats["approx_kl"].append(((ratio - 1) - log_ratio).mean().item())
    policy.set_training_mode(False)
    return {k: float(np.mean(v)) for k, v in stats.items()}


def bc_warm_start(policy: ActorCriticPolicy, demos: Transitions, *, epochs: int,
                  batch_size: int, learning_rate: float, generator: torch.Generator
                  ) -> float:
    """Behavioural cloning of the actor on ``demos``: maximise log pi(a_E | s) for ``epochs``
    passes; returns the last epoch's mean negative log-likelihood."""
    policy.set_training_mode(True)
    optimizer = nets.adam(policy.parameters(), lr=learning_rate)
    x, a = torch.as_tensor(demos.obs), action_tensor(demos.actions)
    loss_sum = 0.0
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        loss_sum = 0.0
        for start in range(0, len(x), batch_size):
            mb = order[start:start + batch_size]
            log_prob = policy.get_distribution(x[mb]).log_prob(a[mb])
            loss = -log_prob.mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            loss_sum += loss.item() * len(mb)
    policy.set_training_mode(False)
    return loss_sum / max(len(x), 1)


def settings_of(config: Any) -> PPOSettings:
    return PPOSettings(**{f.name: getattr(config, f.name)
                          for f in dataclasses.fields(PPOSettings)})
