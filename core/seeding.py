"""Every seed derived from another seed, in one place: one named derivation per use.

A run is reproducible when each random source takes a seed and each seed comes from a named
derivation below, never from ad-hoc arithmetic at the call site. Seeds are non-negative and below
``SEED_LIMIT`` (libsumo and highway-env take 31-bit seeds). The derivations are fixed: changing one
changes every dataset, run and board made with it, so a change is a new schema version.
"""

from __future__ import annotations

import zlib

import numpy as np

SEED_LIMIT = 2**31 - 1


def draw(rng: np.random.Generator) -> int:
    """A fresh seed from a generator (the env's next episode, a DAgger round's rollouts)."""
    return int(rng.integers(SEED_LIMIT))


def dataset_episode_seeds(seed: int, episodes: int) -> list[int]:
    """The env seed of each episode of a demonstrations dataset (numpy ``SeedSequence``)."""
    state = np.random.SeedSequence(seed).generate_state(episodes, dtype=np.uint32)
    return [int(s) & 0x7FFFFFFF for s in state]


def dataset_driver_seed(seed: int, episode: int) -> int:
    """The driving policy's seed for one dataset episode: independent of the other episodes (and
    of which process samples it), as the env's own per-episode seed makes the traffic."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0]) & 0x7FFFFFFF


def rollout_episode_seeds(seed: int, episodes: int) -> list[int]:
    """The env seed of each episode of a closed-loop rollout (evaluation, DAgger's rounds)."""
    return [int(s) for s in np.random.default_rng(seed).integers(0, SEED_LIMIT, size=episodes)]


def child_seed(seed: int, index: int) -> int:
    """The ``index``-th seed derived from ``seed`` (a task's n-th env, a worker's env)."""
    return int(np.random.default_rng([seed, index]).integers(SEED_LIMIT))


def evaluation_seed(base: int, scenario: str, split: str) -> int:
    """A suite's evaluation seed for one scenario split: ``base`` offset by a stable hash of
    ``scenario/split``, so every split is measured on its own initial states."""
    return base + zlib.crc32(f"{scenario}/{split}".encode()) % 100_000


def sampler_env_seeds(seed: int, sampler: int, envs: int) -> list[int]:
    """The seed of each env of a task's ``sampler``-th parallel sampler (a stream of its own,
    apart from ``child_seed``'s: the entropy has three words, not two)."""
    rng = np.random.default_rng([seed, sampler, envs])
    return [int(s) for s in rng.integers(SEED_LIMIT, size=envs)]
