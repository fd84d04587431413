"""Networks shared by the methods: the imitation policy with its action heads, and discriminators.

The policy is an MLP over (optionally stacked) observations, standardised with statistics of the
training data kept as buffers (so they travel with the weights), followed by one head:

- ``categorical`` — one softmax per discrete action component (``MultiDiscrete``/``Discrete``); on a
  ``Box`` each dimension is cut into ``bins`` equal bins. Cross-entropy over bins cannot average two
  modes into an action neither takes, the cure for Gaussian BC's mean-seeking.
- ``gaussian`` — a diagonal Gaussian with state-independent log-std (``Box`` only).
- ``mixture`` — a mixture of ``components`` diagonal Gaussians (``Box`` only).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from torch.nn import functional as F

from roadmimic.agents.settings import HEADS, SettingsError
from roadmimic.agents.spaces import action_dims, is_discrete
from roadmimic.core.userinput import Problem

# The most parameters one network may have: 400 MB of float32 weights, which training holds four
# times over (weights, gradients, Adam's two moments) in 1.6 GB, inside the sandbox's default
# 8 GiB. Checked before anything is allocated, since the sizes come from strangers' files: an
# observation of 100,000 stacked 64 times into a 4096-wide layer would be 10^10 (100 GB).
MAX_PARAMETERS = 10**8


def adam(params, **settings) -> torch.optim.Adam:
    """torch's Adam, in its fused kernel: every method's optimiser. The other two kernels take the
    square root of the second moment from MKL's vector library, whose square root refines the
    CPU's approximate reciprocal square root (``rsqrtps``), which Intel's and AMD's CPUs compute
    differently, so the weights differed in their last bits between them on the pinned platform.
    The fused kernel's square root is the exact one
    (docs/architecture.md#determinism-across-machines)."""
    return torch.optim.Adam(params, fused=True, **settings)


def mlp_parameters(sizes: list[int]) -> int:
    """The weights and biases of ``mlp(sizes)``."""
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:]))


def check_parameters(sizes: list[int], field: str, extra: int = 0) -> None:
    """Refuse, naming the setting ``field``, an MLP of ``sizes`` (plus ``extra`` parameters of
    its heads) past ``MAX_PARAMETERS``, before it is allocated."""
    count = mlp_parameters([int(n) for n in sizes]) + int(extra)
    if count > MAX_PARAMETERS:
        shape = " -> ".join(str(int(n)) for n in sizes)
        raise SettingsError(Problem(f"the network ({shape}) would have {count:.3g} parameters, "
                                    f"more than {MAX_PARAMETERS:.0e} (nets.MAX_PARAMETERS)",
                                    field))


def mlp(sizes: list[int], activation: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class Standardiser(nn.Module):
    """``(x - mean) / std`` with statistics fitted once on training data (buffers, not weights)."""

    def __init__(self, size: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    def fit(self, x: np.ndarray) -> None:
        x = torch.as_tensor(x, dtype=torch.float32)
        self.mean.copy_(x.mean(0))
        self.std.copy_(x.std(0).clamp_min(1e-3) if len(x) > 1 else torch.ones_like(self.std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class PolicyNet(nn.Module):
    """Observation (stacked ``history`` frames) -> action distribution (module docstring)."""

    def __init__(self, obs_dim: int, action_space: spaces.Space, *, head: str,
                 hidden: tuple[int, ...] = (256, 256), history: int = 1, bins: int = 21,
                 components: int = 5):
        super().__init__()
        if head == "categorical":
            outputs = (sum(action_dims(action_space)) if is_discrete(action_space)
                       else bins * int(np.prod(action_space.shape)))
            log_std = 0
        else:
            k, act = (1 if head == "gaussian" else components), int(np.prod(action_space.shape))
            outputs, log_std = k * act + (k if k > 1 else 0), k * act
        check_parameters([obs_dim * history, *hidden], "hidden",
                         (hidden[-1] + 1) * outputs + log_std)
        if head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, not {head!r}")
        if head != "categorical" and is_discrete(action_space):
            raise ValueError(f"head {head!r} needs a Box action space; use 'categorical'")
        self.head = head
        self.discrete = is_discrete(action_space)
        self.scalar = isinstance(action_space, spaces.Discrete)  # actions are ints, not vectors
        in_dim = obs_dim * history
        self.norm = Standardiser(in_dim)
        self.trunk = mlp([in_dim, *hidden], nn.Tanh)
        self.trunk.append(nn.Tanh())
        width = hidden[-1]
        if self.discrete:
            self.dims = action_dims(action_space)
        else:
            self.act_dim = int(np.prod(action_space.shape))
            self.register_buffer("low", torch.as_tensor(action_space.low, dtype=torch.float32))
            self.register_buffer("high", torch.as_tensor(action_space.high, dtype=torch.float32))
            if head == "categorical":
                self.dims = [bins] * self.act_dim
        if head == "categorical":
            self.out = nn.Linear(width, sum(self.dims))
        else:
            k = 1 if head == "gaussian" else components
            self.k = k
            self.out = nn.Linear(width, k * self.act_dim + (k if k > 1 else 0))
            self.log_std = nn.Parameter(torch.full((k, self.act_dim), -0.5))

    # --- distributions --------------------------------------------------------------------------

    def _features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.trunk(self.norm(obs))

    def _bin_index(self, actions: torch.Tensor) -> torch.Tensor:
        """Box actions -> bin indices per dimension (categorical head on a Box)."""
        frac = (actions - self.low) / (self.high - self.low)
        return (frac * self.dims[0]).long().clamp(0, self.dims[0] - 1)

    def _bin_centres(self, index: torch.Tensor) -> torch.Tensor:
        return self.low + (index.float() + 0.5) / self.dims[0] * (self.high - self.low)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(a|s) per row (the BC loss is its negative mean)."""
        h = self._features(obs)
        if self.head == "categorical":
            logits = torch.split(self.out(h), self.dims, dim=-1)
            index = actions.long() if self.discrete else self._bin_index(actions)
            index = index.reshape(len(obs), -1)
            return sum(-F.cross_entropy(lg, index[:, i], reduction="none")
                       for i, lg in enumerate(logits))
        means, log_std, log_w = self._gaussians(h)
        a = actions.reshape(len(obs), 1, -1)
        comp = (-0.5 * ((a - means) / log_std.exp()) ** 2 - log_std
                - 0.5 * math.log(2 * math.pi)).sum(-1)
        return torch.logsumexp(comp + log_w, dim=-1)

    def _gaussians(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.out(h)
        n = len(h)
        means = out[:, : self.k * self.act_dim].reshape(n, self.k, self.act_dim)
        if self.k == 1:
            log_w = torch.zeros(n, 1)
        else:
            log_w = F.log_softmax(out[:, self.k * self.act_dim:], dim=-1)
        return means, self.log_std.clamp(-5, 2).expand(n, -1, -1), log_w

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, deterministic: bool,
               generator: torch.Generator | None = None) -> np.ndarray:
        """Actions for a batch: the mode when ``deterministic`` (for a mixture, the mean of the
        heaviest component), else a sample drawn with ``generator``."""
        h = self._features(obs)
        if self.head == "categorical":
            picks = []
            for lg in torch.split(self.out(h), self.dims, dim=-1):
                if deterministic:
                    picks.append(lg.argmax(-1))
                else:
                    picks.append(torch.multinomial(F.softmax(lg, -1), 1, generator=generator)[:, 0])
            index = torch.stack(picks, dim=-1)
            if self.discrete:
                index = index[:, 0] if self.scalar else index
                return index.numpy().astype(np.int64)
            return self._bin_centres(index).numpy().astype(np.float32)
        means, log_std, log_w = self._gaussians(h)
        if deterministic:
            comp = log_w.argmax(-1)
        else:
            comp = torch.multinomial(log_w.exp(), 1, generator=generator)[:, 0]
        rows = torch.arange(len(h))
        a = means[rows, comp]
        if not deterministic:
            noise = torch.randn(a.shape, generator=generator)
            a = a + noise * log_std[rows, comp].exp()
        return torch.maximum(torch.minimum(a, self.high), self.low).numpy().astype(np.float32)


def encode_actions(actions: np.ndarray, space: spaces.Space) -> torch.Tensor:
    """Actions as discriminator inputs: one-hot per discrete component, else the raw vector."""
    a = torch.as_tensor(np.asarray(actions))
    if not is_discrete(space):
        return a.float().reshape(len(a), -1)
    a = a.long().reshape(len(a), -1)
    return torch.cat([F.one_hot(a[:, i], n).float() for i, n in enumerate(action_dims(space))],
                     dim=-1)


def encoded_action_size(space: spaces.Space) -> int:
    return sum(action_dims(space)) if is_discrete(space) else int(np.prod(space.shape))


class Discriminator(nn.Module):
    """A logit network over concatenated inputs (e.g. (s, a) for GAIL, (s, s') for GAIfO), with
    the inputs standardised by statistics of the expert data."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...] = (128, 128)):
        super().__init__()
        check_parameters([in_dim, *hidden, 1], "disc_hidden")
        self.norm = Standardiser(in_dim)
        self.net = mlp([in_dim, *hidden, 1], nn.Tanh)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(x)).squeeze(-1)
