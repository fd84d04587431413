"""Closed-loop rollouts of a policy in a ParallelEnv: the one home of episode collection.

DAgger rolls out its mixture and has the expert label every visited state, apprenticeship learning
estimates feature expectations, evaluation measures safety and progress — all through ``collect``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from roadmimic.agents.data.transitions import Transitions
from roadmimic.envs import seeding

ActFn = Callable[[dict[str, np.ndarray], dict[str, np.ndarray] | None], dict[str, Any]]


@dataclasses.dataclass
class Rollouts:
    transitions: Transitions  # actions are the ones taken
    labels: np.ndarray | None  # the expert's action at each row's observation, if asked
    returns: list[float]  # summed env reward per trajectory (vehicle x episode)
    ends: list[str]  # per trajectory: collision / off_road / arrived / horizon / ...
    distance: list[float]  # per trajectory: metres driven (0 without kinematic records)
    episodes: int
    keys: list[tuple[int, str]]  # per trajectory: (episode index, agent id), to pair rollouts
    records: list[dict[str, Any]] | None = None  # per row: the kinematic record after the step

    @property
    def agent_steps(self) -> int:
        return len(self.transitions)


def collect(env: Any, act: ActFn, *, episodes: int, seed: int, oracle: Any = None,
            on_reset: Callable[[], None] | None = None, max_agent_steps: int | None = None,
            keep_records: bool = False) -> Rollouts:
    """Run ``episodes`` episodes (seeds from ``seed``), acting with ``act(obs, labels)`` where
    ``labels`` are ``oracle.label(...)`` for the live agents (``None`` without an oracle).
    Stops early before a step that would take more than ``max_agent_steps`` agent-steps in all.
    ``keep_records`` keeps each row's kinematic record (the state the action led to) for metrics."""
    rows: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "done", "traj", "step")}
    labels: list[Any] = []
    returns: list[float] = []
    ends: list[str] = []
    distance: list[float] = []
    keys: list[tuple[int, str]] = []
    records: list[dict[str, Any]] = []
    policy_step = float(getattr(env, "cfg", {}).get("timing", {}).get("policy_step", 0.0))
    taken = done_episodes = 0
    budget_left = True
    for episode, ep_seed in enumerate(seeding.rollout_episode_seeds(seed, episodes)):
        if not budget_left:
            break
        obs, _ = env.reset(seed=ep_seed)
        done_episodes += 1
        if on_reset is not None:
            on_reset()
        traj_of: dict[str, int] = {}
        age: dict[str, int] = {}
        while env.agents:
            if max_agent_steps is not None and taken + len(env.agents) > max_agent_steps:
                budget_left = False
                break
            live = {a: obs[a] for a in env.agents}
            for a in live:
                if a not in traj_of:
                    traj_of[a] = len(returns)
                    returns.append(0.0)
                    ends.append("running")
                    distance.append(0.0)
                    keys.append((episode, a))
            lab = oracle.label(list(live)) if oracle is not None else None
            actions = act(live, lab)
            nxt, rew, term, trunc, info = env.step(actions)
            for a in live:
                k = traj_of[a]
                ended = bool(term.get(a) or trunc.get(a))
                rows["obs"].append(live[a])
                rows["actions"].append(np.asarray(actions[a]))
                rows["next_obs"].append(nxt[a])
                rows["done"].append(bool(term.get(a)))
                rows["traj"].append(k)
                rows["step"].append(age.get(a, 0))
                age[a] = age.get(a, 0) + 1
                if lab is not None:
                    labels.append(np.asarray(lab[a]))
                returns[k] += float(rew.get(a, 0.0))
                record = info.get(a, {}).get("record")
                if keep_records:
                    records.append(record)
                if record is not None:
                    distance[k] += float(record["speed"]) * policy_step
                if ended:
                    ends[k] = info.get(a, {}).get("end", "horizon" if trunc.get(a) else "done")
            taken += len(live)
            obs = nxt
    stacked = {k: np.asarray(v) for k, v in rows.items()}
    if not rows["obs"]:
        raise ValueError("the rollout took no steps")
    transitions = Transitions(obs=stacked["obs"].astype(np.float32), actions=stacked["actions"],
                              next_obs=stacked["next_obs"].astype(np.float32),
                              done=stacked["done"].astype(bool), traj=stacked["traj"],
                              step=stacked["step"])
    return Rollouts(transitions, np.asarray(labels) if oracle is not None else None, returns,
                    ends, distance, done_episodes, keys, records if keep_records else None)
