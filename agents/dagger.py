"""DAgger — dataset aggregation (Ross, Gordon & Bagnell 2011).

BC trains on the expert's states only. DAgger closes the loop: in round i it rolls out the mixture
pi_i = beta_i * expert + (1 - beta_i) * pi_hat_i (per vehicle and step, the expert's action with
probability beta_i), asks the expert to label every state visited, adds those pairs to the
aggregated dataset and retrains pi_hat_{i+1} on all of it. Training on the states the learner
itself reaches bounds the cost by O(eps T) instead of BC's O(eps T^2). Round 1 uses beta_1 = 1
(pure expert, i.e. the demonstrations themselves); the schedule is ``beta_i = beta ** (i - 1)``
(``beta_schedule: exponential``), or ``1`` then ``0`` (``indicator``). Each labelled state is one
expert query, counted against the budget. The policy returned is the round's pi_hat with the best
expert agreement on held-out aggregated data (the paper's "best on validation").
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import torch

from roadmimic.agents.api import Task
from roadmimic.agents.bc import BC, BCConfig
from roadmimic.agents.data.rollout import collect
from roadmimic.agents.data.transitions import Transitions
from roadmimic.agents.spaces import actions_agree
from roadmimic.envs import seeding


@dataclasses.dataclass
class DAggerConfig(BCConfig):
    rounds: int = 6
    episodes_per_round: int = 4
    beta: float = 0.5  # exponential schedule base: beta_i = beta ** (i - 1)
    beta_schedule: str = "exponential"  # exponential | indicator
    epochs: int = 30  # per round (each round warm-starts from the previous weights)

    def __post_init__(self):
        super().__post_init__()
        if self.beta_schedule not in ("exponential", "indicator"):
            raise ValueError(f"beta_schedule must be exponential or indicator, "
                             f"not {self.beta_schedule!r}")
        if not 0 <= self.beta <= 1:
            raise ValueError(f"beta must be in [0, 1], got {self.beta}")


class DAgger(BC):
    name = "dagger"
    needs = frozenset({"demonstrations", "env_access", "expert_queries"})
    summary = "DAgger: roll out, expert labels visited states, aggregate, retrain (Ross 2011)"
    Config = DAggerConfig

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
        data = [(train, train.actions)]
        val = [(held, held.actions)]
        self.fit_supervised(train, train.actions, held, held.actions, rng, round=1, beta=1.0)
        candidates = [copy.deepcopy(self.net.state_dict())]
        env = task.make_env()
        oracle = task.expert(env)
        try:
            for i in range(2, cfg.rounds + 1):
                beta = self.beta(i)
                left = task.budget.remaining(task.usage, "expert_queries")
                left = min(left, task.budget.remaining(task.usage, "env_steps"))
                if left <= 0:
                    break
                roll = collect(env, self._mixture(beta, rng), episodes=cfg.episodes_per_round,
                               seed=seeding.draw(rng), oracle=oracle,
                               on_reset=self.reset, max_agent_steps=int(min(left, 2**62)))
                visited, labels = roll.transitions, roll.labels
                new_train, new_held = visited.split_trajectories(cfg.validation, rng)
                tr_idx = np.isin(visited.traj, np.unique(new_train.traj))
                data.append((new_train, labels[tr_idx]))
                val.append((new_held, labels[~tr_idx]))
                x = Transitions.concatenate([d for d, _ in data])
                y = np.concatenate([lab for _, lab in data])
                xv = Transitions.concatenate([d for d, _ in val])
                yv = np.concatenate([lab for _, lab in val])
                self.fit_supervised(x, y, xv, yv, rng, round=i, beta=beta,
                                    on_policy_agreement=float(
                                        actions_agree(visited.actions, labels,
                                                      self.action_space).mean()))
                candidates.append(copy.deepcopy(self.net.state_dict()))
        finally:
            env.close()
        self._keep_best(candidates, val)

    def _mixture(self, beta: float, rng: np.random.Generator):
        """pi_i: per vehicle and step the expert's label with probability beta, else pi_hat's."""
        def act(obs, labels):
            mine = self.act(obs)
            return {a: labels[a] if rng.random() < beta else mine[a] for a in obs}
        return act

    def _keep_best(self, candidates: list[dict], val: list[tuple[Transitions, np.ndarray]]
                   ) -> None:
        xv = Transitions.concatenate([d for d, _ in val])
        yv = np.concatenate([lab for _, lab in val])
        obs = torch.as_tensor(xv.history(self.config.history))
        scores = []
        for state in candidates:
            self.net.load_state_dict(state)
            scores.append(float(actions_agree(self.net.sample(obs, True), yv,
                                              self.action_space).mean()))
        best = int(np.argmax(scores))
        self.net.load_state_dict(candidates[best])
        self.extra["round_agreement"] = scores
        self.extra["best_round"] = best + 1
