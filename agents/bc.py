"""Behavioural cloning: supervised learning of the expert's action from its state.

BC maximises log pi(a_E | s) over the demonstrations, i.e. it fits the expert on the expert's own
state distribution P_data(s); at test time it meets P_pi(s), where one mistake leads to states it
never saw and errors compound, O(eps T^2) (Ross & Bagnell 2010). It needs only demonstrations —
no simulator, no expert queries.

Heads (``agents.nets``): ``categorical`` (cross-entropy over discrete actions or bins; the default
on discrete spaces), ``gaussian`` (the default on Box spaces) and ``mixture``. ``history > 1``
stacks the last observations of each vehicle, for experts whose action depends on the past.
Training stops early when the loss on held-out demonstration trajectories stops improving, and the
best weights on that split are kept.
"""

from __future__ import annotations

import copy
import dataclasses
from collections import deque

import numpy as np
import torch

from roadmimic.agents import settings
from roadmimic.agents.api import Agent, Task
from roadmimic.agents.nets import PolicyNet, adam
from roadmimic.agents.spaces import actions_agree, is_discrete
from roadmimic.data.transitions import Transitions


@dataclasses.dataclass
class BCConfig:
    head: str = "auto"  # categorical | gaussian | mixture; auto: categorical if discrete
    hidden: tuple[int, ...] = (256, 256)
    history: int = 1  # observations stacked per vehicle (1 = Markov policy)
    bins: int = 21  # categorical head on a Box space: bins per action dimension
    components: int = 5  # mixture head: Gaussian components
    epochs: int = 60
    batch_size: int = 256
    learning_rate: float = 1e-3
    weight_decay: float = 1e-5
    validation: float = 0.15  # fraction of demonstration trajectories held out
    patience: int = 8  # epochs without a better validation loss before stopping

    def __post_init__(self):  # every bound is in agents/settings.py
        settings.check_config(self)


class BC(Agent):
    name = "bc"
    needs = frozenset({"demonstrations"})
    summary = "behavioural cloning: supervised log-likelihood of expert actions (Pomerleau 1991)"
    Config = BCConfig
    version = 2  # Adam's fused kernel (nets.adam)

    def __init__(self, config=None, *, seed: int = 0, **settings):
        super().__init__(config, seed=seed, **settings)
        self.net: PolicyNet | None = None
        self._history: dict[str, deque] = {}
        self._generator = torch.Generator().manual_seed(self.seed)

    def fit(self, task: Task) -> None:
        data = task.demonstrations()
        self._build()
        train, held = data.split_trajectories(self.config.validation, task.rng)
        self.fit_supervised(train, train.actions, held, held.actions, task.rng)

    # --- the supervised step, shared with DAgger -------------------------------------------------

    def _build(self) -> None:
        head = self.config.head
        if head == "auto":
            head = "categorical" if is_discrete(self.action_space) else "gaussian"
        self.net = PolicyNet(int(np.prod(self.observation_space.shape)), self.action_space,
                             head=head, hidden=tuple(self.config.hidden),
                             history=self.config.history, bins=self.config.bins,
                             components=self.config.components)

    def fit_supervised(self, train: Transitions, train_labels: np.ndarray, held: Transitions,
                       held_labels: np.ndarray, rng: np.random.Generator,
                       **log_extra: float) -> float:
        """Fit ``self.net`` to (observation history, label) pairs with early stopping on
        ``held`` (or on ``train`` if ``held`` is empty); returns the best held-out loss."""
        cfg = self.config
        x = torch.as_tensor(train.history(cfg.history))
        y = torch.as_tensor(np.asarray(train_labels))
        if len(held) == 0:
            held, held_labels = train, train_labels
        xv = torch.as_tensor(held.history(cfg.history))
        yv = torch.as_tensor(np.asarray(held_labels))
        self.net.norm.fit(x.numpy())
        opt = adam(self.net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        best, best_state, waited = float("inf"), copy.deepcopy(self.net.state_dict()), 0
        for epoch in range(cfg.epochs):
            order = torch.as_tensor(rng.permutation(len(x)))
            total = 0.0
            for start in range(0, len(x), cfg.batch_size):
                idx = order[start:start + cfg.batch_size]
                loss = -self.net.log_prob(x[idx], y[idx]).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(idx)
            with torch.no_grad():
                val = float(-self.net.log_prob(xv, yv).mean())
                agree = float(actions_agree(self.net.sample(xv, True), yv.numpy(),
                                            self.action_space).mean())
            self.log(epoch=epoch, train_loss=total / len(x), val_loss=val, val_agreement=agree,
                     **log_extra)
            if val < best - 1e-4:
                best, best_state, waited = val, copy.deepcopy(self.net.state_dict()), 0
            else:
                waited += 1
                if waited >= cfg.patience:
                    break
        self.net.load_state_dict(best_state)
        return best

    # --- acting ---------------------------------------------------------------------------------

    def act(self, observations, deterministic: bool = True):
        agents = list(observations)
        if not agents:
            return {}
        obs = np.stack([np.asarray(observations[a], np.float32) for a in agents])
        if self.config.history > 1:
            obs = self._stack(agents, obs)
        with torch.no_grad():
            actions = self.net.sample(torch.as_tensor(obs), deterministic, self._generator)
        return {a: actions[i] for i, a in enumerate(agents)}

    def _stack(self, agents: list[str], obs: np.ndarray) -> np.ndarray:
        rows = []
        for a, o in zip(agents, obs):
            h = self._history.get(a)
            if h is None:  # a new vehicle: pad its past with its first observation
                h = self._history[a] = deque([o] * self.config.history,
                                             maxlen=self.config.history)
            else:
                h.append(o)
            rows.append(np.concatenate(list(h)))
        return np.stack(rows)

    def reset(self) -> None:
        self._history = {}
        self._generator = torch.Generator().manual_seed(self.seed)

    def modules(self):
        return {"policy": self.net}
