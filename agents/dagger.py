"""DAgger — dataset aggregation (Ross, Gordon & Bagnell 2011).

BC trains on the expert's states only. DAgger closes the loop: in round i it rolls out the mixture
pi_i = beta_i * expert + (1 - beta_i) * pi_hat_i (per vehicle and step, the expert's action with
probability beta_i), asks the expert to label every state visited, adds those pairs to the
aggregated dataset and retrains pi_hat_{i+1} on all of it. Training on the states the learner
itself reaches bounds the cost by O(eps T) instead of BC's O(eps T^2). Round 1 uses beta_1 = 1
(pure expert, i.e. the demonstrations themselves); the schedule is ``beta_i = beta ** (i - 1)``
(``beta_schedule: exponential``), or ``1`` then ``0`` (``indicator``). Each labelled state is one
expert query, counted against the budget.

Which pi_hat_i is returned (``select``):

- ``on_policy`` (the default): the round whose policy disagrees least with the expert on its *own*
  rollouts — the cost under its own state distribution, which the paper's guarantee is about
  ("the best policy on the sequence of its own distributions"). A disagreement is an action error
  past the tolerances of ``envs.actions.action_mistakes`` (|Δa| > 0.75 m/s², a lane mismatch, or
  |Δδ| > 0.05 rad; a lane change toward no lane is the keep the simulator makes of it; exact
  agreement on tasks without physical units, e.g. Gymnasium envs), with
  failure absorbing: a vehicle that crashed or left the road counts a mistake at every later age
  of the rollout. The mixture rollouts cannot measure it while beta_i > 0 (half the actions of
  round 2 are the expert's), so after training pi_hat_i the method rolls out pi_hat_i alone
  (beta = 0) for ``selection_episodes`` episodes with the expert labelling every state. Those
  rollouts cost env steps and expert queries like any other (counted against the same budgets),
  and their labelled states are aggregated like the mixture's, so no label is wasted. When the
  next round's mixture is pi_hat_i alone (beta_{i+1} = 0, e.g. the indicator schedule) its
  rollouts score pi_hat_i and no extra rollout is made. Before each round's collection the
  method keeps back the agent-steps the next selection rollouts will need (``_reserve``), so the
  last round's policy gets scored too. A policy
  whose selection rollouts the budget cut short is not scored (a shorter rollout sees fewer
  compounding steps and would look better than it is); if none is scored, ``validation`` decides.
- ``validation``: the round with the best expert agreement on held-out aggregated data (the
  paper's "best on validation"). That data is mostly expert states, the quantity covariate shift
  says is the wrong one to optimise; kept as a setting for comparison.

A budget that runs out mid-round ends training: the rounds trained so far are the candidates.

With ``workers > 1`` a round's episodes are rolled out in that many processes at once, one env
each (``Sampler.episodes``): each gets a copy of pi_hat_i (``MixtureActor``), its share of the
episodes, of the budget left and a noise stream of its own, and the expert labels the states
where the env lives. With one worker the rollouts run in this process. The supervised fits
stay in this process, and they are most of DAgger's time (``roadmimic perf train dagger``).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from typing import Any

import numpy as np
import torch

from roadmimic.agents.api import Task
from roadmimic.agents.bc import BC, BCConfig
from roadmimic.agents.spaces import actions_agree
from roadmimic.core import seeding
from roadmimic.data.rollout import NoStepsLeft, Rollouts, collect
from roadmimic.data.transitions import Transitions


@dataclasses.dataclass
class DAggerConfig(BCConfig):
    rounds: int = 6
    episodes_per_round: int = 4
    beta: float = 0.5  # exponential schedule base: beta_i = beta ** (i - 1)
    beta_schedule: str = "exponential"  # exponential | indicator
    epochs: int = 30  # per round (each round warm-starts from the previous weights)
    select: str = "on_policy"  # on_policy | validation: which round's policy is returned
    selection_episodes: int = 1  # on_policy: episodes of pi_hat_i alone that score it
    workers: int = 1  # processes rolling out episodes (this one included; one env each)



class DAgger(BC):
    name = "dagger"
    needs = frozenset({"demonstrations", "env_access", "expert_queries"})
    summary = "DAgger: roll out, expert labels visited states, aggregate, retrain (Ross 2011)"
    Config = DAggerConfig
    version = 3  # 3: its cost compares lane changes as the road allows them (envs.actions)

    def beta(self, i: int) -> float:
        """beta_i for round i = 1, 2, ...; beta_1 = 1 (round 1 is the demonstrations)."""
        if self.config.beta_schedule == "indicator":
            return 1.0 if i == 1 else 0.0
        return float(self.config.beta ** (i - 1))

    def fit(self, task: Task) -> None:
        cfg = self.config
        rng = task.rng
        demos = task.demonstrations()
        self._build()
        train, held = demos.split_trajectories(cfg.validation, rng)
        self._data = [(train, train.actions)]
        self._val = [(held, held.actions)]
        self.timing = {"sampling": 0.0, "policy_update": 0.0}  # roadmimic perf train
        self.fit_supervised(train, train.actions, held, held.actions, rng, round=1, beta=1.0)
        candidates = [copy.deepcopy(self.net.state_dict())]
        on_policy: list[float | None] = [None]  # per candidate; None = not scored
        self._episode_steps = 0  # the most agent-steps one episode has taken so far
        on = cfg.select == "on_policy"
        env, oracle = self._open(task)
        codec = getattr(env, "codec", None)  # roadmimic envs: actions in physical units
        try:
            for i in range(1, cfg.rounds + 1):
                if i > 1:
                    beta = self.beta(i)
                    reserve = self._reserve(env) if on else 0  # to score this round's policy
                    roll = self._rollout(task, env, oracle, beta, cfg.episodes_per_round, rng,
                                         reserve)
                    if roll is None:
                        break
                    if on and beta == 0 and roll.complete and on_policy[-1] is None:
                        on_policy[-1] = self._cost(roll, codec)  # pi_hat_{i-1} alone
                    self._aggregate(roll, rng)
                    x, y, xv, yv = self._aggregated()
                    self.fit_supervised(x, y, xv, yv, rng, round=i, beta=beta,
                                        rollout_error=self._cost(roll, codec))
                    candidates.append(copy.deepcopy(self.net.state_dict()))
                    on_policy.append(None)
                if on and (i == cfg.rounds or self.beta(i + 1) > 0):
                    roll = self._rollout(task, env, oracle, 0.0, cfg.selection_episodes, rng, 0)
                    if roll is None:
                        break
                    if roll.complete:
                        on_policy[-1] = self._cost(roll, codec)
                    if i < cfg.rounds:
                        self._aggregate(roll, rng)
                    if not roll.complete:
                        break
        finally:
            self._close()
        self._keep_best(candidates, on_policy)
        self.extra["timing"] = dict(self.timing)

    def fit_supervised(self, *args: Any, **kwargs: Any) -> float:
        t0 = time.perf_counter()
        try:
            return super().fit_supervised(*args, **kwargs)
        finally:
            self.timing["policy_update"] += time.perf_counter() - t0

    def sampling_only(self, task: Task, agent_steps: int) -> tuple[int, float]:
        """Roll out the untrained policy alone with the expert labelling every state, as a
        round does (one episode per worker at a time), learning nothing, within the task's
        budget: (agent-steps taken, seconds) (``roadmimic perf train``)."""
        self.observation_space, self.action_space = task.observation_space, task.action_space
        self._build()
        self.timing, self._episode_steps = {"sampling": 0.0}, 0
        env, oracle = self._open(task)
        taken, start = 0, time.perf_counter()
        try:
            while taken < agent_steps:
                roll = self._rollout(task, env, oracle, 0.0, self.config.workers, task.rng, 0)
                if roll is None:
                    break
                taken += roll.agent_steps
        finally:
            self._close()
        return taken, time.perf_counter() - start

    # --- rounds ---------------------------------------------------------------------------------

    def _rollout(self, task: Task, env: Any, oracle: Any, beta: float, episodes: int,
                 rng: np.random.Generator, reserve: int) -> Rollouts | None:
        """``episodes`` episodes of the mixture with the expert labelling every state, within
        the budget less ``reserve`` agent-steps; ``None`` when not one step fits."""
        left = min(task.budget.remaining(task.usage, "expert_queries"),
                   task.budget.remaining(task.usage, "env_steps")) - reserve
        if left <= 0:
            return None
        t0 = time.perf_counter()
        try:
            if self.config.workers > 1:
                roll = self._rollout_in_workers(self._sampler, beta, episodes, seeding.draw(rng),
                                                int(min(left, 2**62)))
            else:
                roll = collect(env, self._mixture(beta, rng), episodes=episodes,
                               seed=seeding.draw(rng), oracle=oracle, on_reset=self.reset,
                               max_agent_steps=int(min(left, 2**62)))
        except NoStepsLeft:
            return None
        finally:
            self.timing["sampling"] += time.perf_counter() - t0
        if roll is None:
            return None
        if roll.complete:
            self._episode_steps = max(self._episode_steps,
                                      int(np.ceil(roll.agent_steps / roll.episodes)))
        return roll

    def _open(self, task: Task) -> tuple[Any, Any]:
        """(the env, its expert oracle) with one worker; with more, a labelling sampler's
        first env (what the envs share: codec, horizon) and no oracle (the workers label where
        their envs are). ``_close`` closes what it opened."""
        if self.config.workers == 1:
            env = task.make_env()
            self._close = env.close
            return env, task.expert(env)
        self._sampler = task.make_sampler(workers=self.config.workers, labels=True,
                                          auto_reset=False)
        self._close = self._sampler.close
        return self._sampler.first_env, None

    def _rollout_in_workers(self, sampler: Any, beta: float, episodes: int, seed: int,
                            max_agent_steps: int) -> Rollouts | None:
        """``episodes`` episodes spread over the sampler's workers, each with a copy of
        pi_hat_i, its own episode seeds and noise, and an equal share of ``max_agent_steps``."""
        w = sampler.workers
        counts = [episodes // w + (k < episodes % w) for k in range(w)]
        policy = self._snapshot()
        parts = sampler.episodes(
            [MixtureActor(policy, beta, seeding.child_seed(seed, w + k)) for k in range(w)],
            counts, [seeding.child_seed(seed, k) for k in range(w)], [max_agent_steps // w] * w)
        taken = [part for part in parts if part is not None]  # None: no episodes, or no room
        if not taken:
            return None
        roll = Rollouts.concatenate(taken)
        roll.complete = roll.complete and len(taken) == sum(1 for n in counts if n)
        return roll

    def _snapshot(self) -> BC:
        """pi_hat_i alone (a BC agent with this one's weights), to send to the workers."""
        policy = BC(self.config, seed=self.seed)
        policy.observation_space, policy.action_space = self.observation_space, self.action_space
        policy._build()
        policy.net.load_state_dict(self.net.state_dict())
        return policy

    def _reserve(self, env: Any) -> int:
        """Agent-steps kept back for the selection rollouts of the policy a round trains: a full
        episode of every possible agent (exact where a fixed number of vehicles is controlled;
        loose on SUMO scenarios that control a fraction of departures), or, for envs without a
        known horizon, the largest episode seen so far with half again to spare. What earlier
        policies took is no guide: one that crashes early takes short episodes."""
        bound = getattr(env, "max_steps", None)
        if bound is not None:
            need = bound * len(env.possible_agents)
        else:
            need = int(np.ceil(1.5 * self._episode_steps))
        return self.config.selection_episodes * need

    def _mixture(self, beta: float, rng: np.random.Generator):  # one worker: in this process
        """pi_i: per vehicle and step the expert's label with probability beta, else pi_hat's."""
        def act(obs, labels):
            mine = self.act(obs)
            return {a: labels[a] if rng.random() < beta else mine[a] for a in obs}
        return act

    def _aggregate(self, roll: Rollouts, rng: np.random.Generator) -> None:
        """Add the labelled states to the aggregate, whole trajectories held out for validation."""
        visited, labels = roll.transitions, roll.labels
        new_train, new_held = visited.split_trajectories(self.config.validation, rng)
        tr_idx = np.isin(visited.traj, np.unique(new_train.traj))
        self._data.append((new_train, labels[tr_idx]))
        self._val.append((new_held, labels[~tr_idx]))

    def _aggregated(self) -> tuple[Transitions, np.ndarray, Transitions, np.ndarray]:
        return (Transitions.concatenate([d for d, _ in self._data]),
                np.concatenate([lab for _, lab in self._data]),
                Transitions.concatenate([d for d, _ in self._val]),
                np.concatenate([lab for _, lab in self._val]))

    def _cost(self, roll: Rollouts, codec: Any) -> float:
        """Disagreement with the expert on a rollout, per agent-step, failure absorbing."""
        actions, labels = roll.transitions.actions, roll.labels
        wrong = (codec.mistakes(actions, labels, roll.commands, roll.side_lanes)
                 if codec is not None
                 else ~actions_agree(actions, labels, self.action_space))
        per = roll.absorbing(wrong)
        return float(np.concatenate(per).mean())

    # --- the returned policy --------------------------------------------------------------------

    def _keep_best(self, candidates: list[dict], on_policy: list[float | None]) -> None:
        _, _, xv, yv = self._aggregated()
        obs = torch.as_tensor(xv.history(self.config.history))
        agreement = []
        for state in candidates:
            self.net.load_state_dict(state)
            agreement.append(float(actions_agree(self.net.sample(obs, True), yv,
                                                 self.action_space).mean()) if len(yv) else 0.0)
        scored = [i for i, c in enumerate(on_policy) if c is not None]
        if self.config.select == "on_policy" and scored:
            best = min(scored, key=lambda i: (on_policy[i], i))
            rule = "on_policy"
        else:
            best = int(np.argmax(agreement))
            rule = "validation"
        self.net.load_state_dict(candidates[best])
        del self._data, self._val
        self.extra.update(round_agreement=agreement, round_on_policy_error=on_policy,
                          best_round=best + 1, selected_by=rule)


class MixtureActor:
    """pi_i for a worker process: a copy of pi_hat_i, the expert's label with probability beta
    per vehicle and step, and a noise stream of its own."""

    def __init__(self, policy: BC, beta: float, seed: int):
        self.policy, self.beta, self.rng = policy, beta, np.random.default_rng(seed)

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, obs, labels):
        mine = self.policy.act(obs)
        return {a: labels[a] if self.rng.random() < self.beta else mine[a] for a in obs}
