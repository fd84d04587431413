"""Closed-loop rollouts of a policy in a ParallelEnv: the one home of episode collection.

DAgger rolls out its mixture and has the expert label every visited state, apprenticeship learning
estimates feature expectations, evaluation measures safety and progress — all through ``collect``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from roadmimic.core import seeding
from roadmimic.data.transitions import Transitions

ActFn = Callable[[dict[str, np.ndarray], dict[str, np.ndarray] | None], dict[str, Any]]
FAILURES = ("collision", "off_road")  # the ends that are absorbing failures


class NoStepsLeft(ValueError):
    """``max_agent_steps`` ran out before the rollout's first step: nothing was collected."""


@dataclasses.dataclass
class Rollouts:
    transitions: Transitions  # actions are the ones taken
    labels: np.ndarray | None  # the expert's action at each row's observation, if asked
    returns: list[float]  # summed env reward per trajectory (vehicle x episode)
    ends: list[str]  # per trajectory: collision / off_road / arrived / horizon / ...
    distance: list[float]  # per trajectory: metres driven (0 without kinematic records)
    episodes: int
    # per trajectory: (episode index, the simulator's vehicle id where the env names it, else
    # the agent id), to pair rollouts from the same seed: agent ids follow the order vehicles
    # appear in, which on SUMO's flows depends on how the controlled ones drive
    keys: list[tuple[int, str]]
    records: list[dict[str, Any]] | None = None  # per row: the kinematic record after the step
    complete: bool = True  # False when max_agent_steps cut the last episode short
    commands: np.ndarray | None = None  # (N, 2) the expert's unquantised command per row, if kept
    # (N, 2) per row: a lane to the left, to the right, where the action was taken (the env's
    # info["side_lanes"], None where it gives none): lane changes compare as the road allows
    side_lanes: np.ndarray | None = None

    @property
    def agent_steps(self) -> int:
        return len(self.transitions)

    @classmethod
    def concatenate(cls, parts: list[Rollouts]) -> Rollouts:
        """One rollout of several collected apart (a sampler's workers): trajectory ids and
        episode indices made distinct, in the order given; complete if every part is."""
        first_episode = np.cumsum([0] + [p.episodes for p in parts])
        keys = [(int(e) + int(first_episode[i]), a) for i, p in enumerate(parts)
                for e, a in p.keys]
        labels = [p.labels for p in parts]
        commands = [p.commands for p in parts]
        sides = [p.side_lanes for p in parts]
        return cls(Transitions.concatenate([p.transitions for p in parts]),
                   np.concatenate(labels) if all(x is not None for x in labels) else None,
                   [r for p in parts for r in p.returns], [e for p in parts for e in p.ends],
                   [d for p in parts for d in p.distance], int(first_episode[-1]), keys,
                   complete=all(p.complete for p in parts),
                   commands=np.concatenate(commands) if all(c is not None for c in commands)
                   else None,
                   side_lanes=np.concatenate(sides) if all(x is not None for x in sides)
                   else None)

    def absorbing(self, wrong: np.ndarray) -> list[np.ndarray]:
        """Per trajectory, the per-row indicators ``wrong`` (e.g. expert disagreement) by age,
        failure absorbing as in Ross & Bagnell's cost: a vehicle that crashed or left the road
        counts 1 at every later age up to the rollout's longest trajectory. Dropping it instead
        would leave only the survivors at late ages and flatter the policies that fail most."""
        by_traj: dict[int, list[float]] = {}
        for k, w in zip(self.transitions.traj, np.asarray(wrong, dtype=float)):
            by_traj.setdefault(int(k), []).append(float(w))
        longest = max((len(v) for v in by_traj.values()), default=0)
        return [np.asarray(v + [1.0] * (longest - len(v)) if self.ends[k] in FAILURES else v)
                for k, v in by_traj.items()]


def collect(env: Any, act: ActFn, *, episodes: int, seed: int, oracle: Any = None,
            on_reset: Callable[[], None] | None = None, max_agent_steps: int | None = None,
            keep_records: bool = False) -> Rollouts:
    """Run ``episodes`` episodes (seeds from ``seed``), acting with ``act(obs, labels)`` where
    ``labels`` are ``oracle.label(...)`` for the live agents (``None`` without an oracle).
    Stops early before a step that would take more than ``max_agent_steps`` agent-steps in all
    (then ``complete`` is False; ``NoStepsLeft`` if not even the first step fits).
    ``keep_records`` keeps each row's kinematic record (the state the action led to) for metrics."""
    rows: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "done", "traj", "step")}
    labels: list[Any] = []
    returns: list[float] = []
    ends: list[str] = []
    distance: list[float] = []
    keys: list[tuple[int, str]] = []
    records: list[dict[str, Any]] = []
    commands: list[Any] = []
    sides: list[Any] = []
    policy_step = float(getattr(env, "cfg", {}).get("timing", {}).get("policy_step", 0.0))
    vehicle = getattr(getattr(env, "unwrapped", env), "sim_id", None) or (lambda a: a)
    taken = done_episodes = 0
    budget_left = True
    for episode, ep_seed in enumerate(seeding.rollout_episode_seeds(seed, episodes)):
        if not budget_left:
            break
        obs, infos = env.reset(seed=ep_seed)
        side_of = {a: i.get("side_lanes") for a, i in infos.items()}  # at the state acted in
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
                    keys.append((episode, vehicle(a)))
            lab = oracle.label(list(live)) if oracle is not None else None
            raw = getattr(oracle, "last_commands", None) if oracle is not None else None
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
                sides.append(side_of.get(a))
                age[a] = age.get(a, 0) + 1
                if lab is not None:
                    labels.append(np.asarray(lab[a]))
                    if raw is not None:
                        commands.append(raw[a])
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
            side_of = {a: i.get("side_lanes") for a, i in info.items()}
    stacked = {k: np.asarray(v) for k, v in rows.items()}
    if not rows["obs"]:
        if not budget_left:
            raise NoStepsLeft(f"max_agent_steps={max_agent_steps} allows not even the first step "
                              f"of {len(env.agents)} agents")
        raise ValueError("the rollout took no steps")
    transitions = Transitions(obs=stacked["obs"].astype(np.float32), actions=stacked["actions"],
                              next_obs=stacked["next_obs"].astype(np.float32),
                              done=stacked["done"].astype(bool), traj=stacked["traj"],
                              step=stacked["step"])
    return Rollouts(transitions, np.asarray(labels) if oracle is not None else None, returns,
                    ends, distance, done_episodes, keys, records if keep_records else None,
                    complete=budget_left,
                    commands=np.asarray(commands, dtype=float).reshape(-1, 2)
                    if commands and len(commands) == len(labels) else None,
                    side_lanes=np.asarray(sides, dtype=bool).reshape(-1, 2)
                    if all(x is not None for x in sides) else None)
