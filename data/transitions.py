"""Transitions as the methods see them: one row per (trajectory, step), numpy arrays.

A *trajectory* is one vehicle's stay in one episode, so ``obs[t+1] == next_obs[t]`` within it.
``datasets.load`` gives the stored form; ``Transitions.from_demonstrations`` flattens it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass
class Transitions:
    obs: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, ...) int64 for discrete spaces, float32 otherwise
    next_obs: np.ndarray  # (N, obs_dim)
    done: np.ndarray  # (N,) bool: terminated here (no successor state); truncation is not done
    traj: np.ndarray  # (N,) int64 trajectory id
    step: np.ndarray  # (N,) int64 steps since the trajectory's first row

    def __len__(self) -> int:
        return len(self.obs)

    @classmethod
    def from_demonstrations(cls, demos: Any) -> Transitions:
        agents = {a: i for i, a in enumerate(sorted(set(demos.agent.tolist())))}
        agent_ix = np.array([agents[a] for a in demos.agent.tolist()], dtype=np.int64)
        traj_key = demos.episode.astype(np.int64) * (len(agents) + 1) + agent_ix
        _, traj = np.unique(traj_key, return_inverse=True)
        step = np.asarray(demos.step, np.int64)
        first = np.full(traj.max() + 1 if len(traj) else 0, np.iinfo(np.int64).max)
        np.minimum.at(first, traj, step)
        return cls(obs=np.asarray(demos.obs, np.float32), actions=np.asarray(demos.actions),
                   next_obs=np.asarray(demos.next_obs, np.float32),
                   done=np.asarray(demos.terminated, bool), traj=traj.astype(np.int64),
                   step=step - first[traj])

    @classmethod
    def concatenate(cls, parts: list[Transitions]) -> Transitions:
        offset, trajs = 0, []
        for p in parts:  # keep trajectory ids distinct across parts
            trajs.append(p.traj + offset)
            offset += int(p.traj.max()) + 1 if len(p) else 0
        fields = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
                  for f in dataclasses.fields(cls) if f.name != "traj"}
        return cls(traj=np.concatenate(trajs), **fields)

    def take(self, index: np.ndarray) -> Transitions:
        return Transitions(**{f.name: getattr(self, f.name)[index]
                              for f in dataclasses.fields(self)})

    def head(self, n: int) -> Transitions:
        return self.take(np.arange(min(n, len(self))))

    def split_trajectories(self, fraction: float, rng: np.random.Generator
                           ) -> tuple[Transitions, Transitions]:
        """(train, held-out) with ``fraction`` of whole trajectories held out (at least one)."""
        ids = np.unique(self.traj)
        if len(ids) < 2 or fraction <= 0:
            return self, self.take(np.arange(0))
        held = rng.choice(ids, size=max(1, int(round(fraction * len(ids)))), replace=False)
        mask = np.isin(self.traj, held)
        return self.take(np.flatnonzero(~mask)), self.take(np.flatnonzero(mask))

    def history(self, length: int) -> np.ndarray:
        """Each row's observation stacked after its ``length - 1`` predecessors in the same
        trajectory (oldest first), padding the start with the first observation."""
        if length <= 1:
            return self.obs
        order = np.lexsort((self.step, self.traj))
        obs, traj = self.obs[order], self.traj[order]
        frames = [obs]
        for lag in range(1, length):
            prev = np.roll(obs, lag, axis=0)
            same = np.roll(traj, lag) == traj
            same[:lag] = False
            earlier = frames[-1]  # fall back to the next-newer frame (pads with the first obs)
            frames.append(np.where(same[:, None], prev, earlier))
        stacked = np.concatenate(frames[::-1], axis=1)
        out = np.empty_like(stacked)
        out[order] = stacked
        return out
