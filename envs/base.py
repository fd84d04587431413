"""The per-vehicle PettingZoo ParallelEnv shared by both simulators, and the backend contract.

A backend (``envs/highway``, ``envs/sumo``) owns one simulation and speaks in simulator vehicle
ids and *commands* (``envs.actions``). This class turns that into the PettingZoo API: controlled
vehicles become agents ``agent_0, agent_1, ...`` in order of appearance, actions are decoded into
commands, observations are built from the backend's ``Snapshot`` (``envs.observation``), each
agent's ``info`` carries its kinematic record and which side lanes there are, and agents leave on
collision, leaving the road, arriving, or at the horizon.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from roadmimic.core import seeding
from roadmimic.envs.actions import ActionCodec, Command
from roadmimic.envs.observation import ObservationBuilder, Snapshot
from roadmimic.envs.scenario import Scenario


class Backend(ABC):
    """One simulation of one resolved scenario split. All ids are simulator vehicle ids."""

    def __init__(self, cfg: dict[str, Any], scenario: Scenario):
        self.cfg = cfg
        self.scenario = scenario

    @abstractmethod
    def reset(self, seed: int) -> None:
        """Build a fresh episode from ``seed``; at least one controlled vehicle must exist after."""

    @abstractmethod
    def controlled(self) -> list[str]:
        """Controlled vehicles in the simulation now, in a deterministic order."""

    @abstractmethod
    def step(self, commands: dict[str, Command]) -> dict[str, str]:
        """Execute one policy step; return ``{id: reason}`` for controlled vehicles that ended
        (``collision``, ``off_road``, ``arrived``). Ended vehicles stop being controlled."""

    @abstractmethod
    def snapshot(self, ended: tuple[str, ...] = ()) -> Snapshot:
        """State for observations and records: every visible vehicle, with records, lane heading
        and side lanes for ``controlled()`` and for ``ended`` (last-known state)."""

    @abstractmethod
    def expert_commands(self, ids: list[str]) -> dict[str, Command]:
        """What the expert would do now for each of ``ids``; must not change the simulation."""

    def expert_rules(self, ids: list[str]) -> dict[str, tuple[str, str]]:
        """Which expert rules made those commands, (acceleration rule, lateral rule) per id, for
        diagnostics (``roadmimic scenarios learnability``); empty when the expert cannot say."""
        return {}

    def render(self) -> np.ndarray | None:
        return None

    def close(self) -> None:
        """Release the simulation."""


class RoadmimicEnv(ParallelEnv):
    """A scenario split as a per-vehicle ``pettingzoo.ParallelEnv`` (see module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, scenario: Scenario, split: str, backend: Backend, seed: int | None,
                 render_mode: str | None = None):
        self.scenario = scenario
        self.split = split
        self.cfg = backend.cfg
        self.backend = backend
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "name": f"roadmimic/{scenario.name}-v"
                                                  f"{self.cfg['version']}"}
        self.codec = ActionCodec(self.cfg["action"])
        self.observer = ObservationBuilder(self.cfg["observation"], self.codec.accel_range)
        self._hold = self.codec.decode(self.codec.constant_velocity())  # the missing-action command
        timing = self.cfg["timing"]
        self.max_steps = int(round(timing["horizon"] / timing["policy_step"]))
        self.possible_agents = [f"agent_{i}" for i in range(self.cfg["controlled"]["max_agents"])]
        self.agents: list[str] = []
        self._seeds = np.random.default_rng(seed)
        self._agent_of: dict[str, str] = {}  # simulator id -> agent id
        self._sim_of: dict[str, str] = {}  # agent id -> simulator id
        self._ended: set[str] = set()
        self.steps = 0
        self.episode_seed: int | None = None

    # --- spaces (one object per scenario, as PettingZoo requires) ---------------------------

    @functools.cache  # noqa: B019 - spaces must be the same object per agent
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observer.space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space:
        return self.codec.space

    # --- episode ------------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._seeds = np.random.default_rng(seed)
        self.episode_seed = seeding.draw(self._seeds)
        self.backend.reset(self.episode_seed)
        self._agent_of, self._sim_of, self._ended = {}, {}, set()
        self.steps = 0
        self.agents = self._admit(self.backend.controlled())
        snap = self.backend.snapshot()
        obs = self._observe(snap, self.agents)
        infos = {a: self._info(snap, a) for a in self.agents}
        return obs, infos

    def step(self, actions: dict[str, Any]):
        decode, sim_of = self.codec.decode, self._sim_of
        commands = {}
        for agent in self.agents:
            action = actions.get(agent)
            # a live agent without an action holds its speed and lane
            commands[sim_of[agent]] = self._hold if action is None else decode(action)
        ended = self.backend.step(commands)
        self.steps += 1
        before = self.agents
        ended_agents = {self._agent_of[s]: reason for s, reason in ended.items()
                        if s in self._agent_of}
        known = set(before)
        arrivals = [a for a in self._admit(self.backend.controlled()) if a not in known]
        snap = self.backend.snapshot(ended=tuple(sim_of[a] for a in ended_agents))
        current = before + arrivals
        obs = self._observe(snap, current)
        horizon = self.steps >= self.max_steps
        # one pass over the agents for everything else they get
        rewards, terminations, truncations, infos = {}, {}, {}, {}
        for a in current:
            info = infos[a] = self._info(snap, a)
            rewards[a] = self._reward(info["record"])
            reason = ended_agents.get(a)
            terminations[a] = reason is not None
            truncations[a] = horizon and reason is None
            if reason is not None:
                info["end"] = reason
        self._ended.update(ended_agents)
        self.agents = [] if horizon else [a for a in current if not terminations[a]]
        return obs, rewards, terminations, truncations, infos

    def _admit(self, sim_ids: list[str]) -> list[str]:
        """Agent ids for controlled vehicles, naming newcomers in order of appearance."""
        agents = []
        for sid in sim_ids:
            if sid not in self._agent_of:
                if len(self._agent_of) >= len(self.possible_agents):
                    continue  # over the cap: the backend should not have offered it
                agent = self.possible_agents[len(self._agent_of)]
                self._agent_of[sid], self._sim_of[agent] = agent, sid
            agent = self._agent_of[sid]
            if agent not in self._ended:
                agents.append(agent)
        return agents

    def _observe(self, snap: Snapshot, agents: list[str]) -> dict[str, np.ndarray]:
        arr = self.observer.build(snap, [self._sim_of[a] for a in agents])
        return {a: arr[i] for i, a in enumerate(agents)}

    def _info(self, snap: Snapshot, agent: str) -> dict[str, Any]:
        """The vehicle's kinematic record, its simulator id and ``side_lanes``: whether the road
        has a lane to its left and to its right now, where its next lane change would go (a
        change toward no lane is a keep: the backends ignore it, ``envs.actions``)."""
        sid = self._sim_of[agent]
        return {"record": dict(snap.records[sid]), "vehicle_id": sid,
                "side_lanes": snap.side_lanes[sid]}

    def _reward(self, record: dict[str, Any]) -> float:
        r = self.cfg["reward"]
        value = r["speed_weight"] * record["speed"] / self.cfg["road"]["speed_limit"]
        value -= r["collision_penalty"] * record["collided"] + r["off_road_penalty"] * record[
            "off_road"]
        return float(value)

    # --- the rest of the API ------------------------------------------------------------------

    def sim_id(self, agent: str) -> str:
        return self._sim_of[agent]

    def render(self) -> np.ndarray | None:
        return self.backend.render()

    def close(self) -> None:
        self.backend.close()


class Expert:
    """The scenario's rule-based expert as a queryable oracle (docs/architecture.md#the-agent-api).

    ``label()`` returns, for live agents, the action the expert would take in the env's *current*
    state, without changing it. Every labelled agent-state counts as one expert query.
    """

    def __init__(self, env: RoadmimicEnv):
        self.env = env
        self.queries = 0
        self.last_commands: dict[str, Command] = {}

    def label(self, agents: list[str] | None = None) -> dict[str, np.ndarray]:
        """Actions for ``agents``; ``last_commands`` keeps the commands they encode, unquantised
        (errors in physical units are measured against those, ``envs.actions``)."""
        agents = list(self.env.agents if agents is None else agents)
        sims = [self.env.sim_id(a) for a in agents]
        commands = self.env.backend.expert_commands(sims)
        self.queries += len(agents)
        self.last_commands = {a: commands[s] for a, s in zip(agents, sims)}
        return {a: self.env.codec.encode(commands[s]) for a, s in zip(agents, sims)}

    def rules(self, agents: list[str]) -> dict[str, tuple[str, str]]:
        """The expert rules behind the labels for ``agents`` now (``Backend.expert_rules``): not
        a query of the oracle's budget, a diagnostic; empty when the backend cannot say."""
        by_sim = self.env.backend.expert_rules([self.env.sim_id(a) for a in agents])
        return {a: by_sim[self.env.sim_id(a)] for a in agents if self.env.sim_id(a) in by_sim}
