"""``roadmimic train`` and ``roadmimic evaluate``: fit a method on a scenario's demonstrations,
then run the saved policy closed-loop and measure it.

Evaluation rolls out the learner for ``episodes`` seeded episodes with the expert labelling every
state it visits (on-policy agreement), and the expert itself from the same seeds, with the learner
asked what it would do at each of those states (agreement on held-out expert states — held out
because evaluation seeds are not the demonstration seeds). Progress is the learner's mean distance
driven per vehicle over the expert's on the same seeds.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

import agents
import envs
from agents.api import Agent, Budget, make_config
from agents.rollout import Rollouts, collect
from agents.spaces import actions_agree
from agents.tasks import scenario_task
from bench import datasets

SCHEMA_VERSION = 1
# What ``roadmimic train`` allows when no ``--budget`` is given (closing note of issue 3).
DEFAULT_BUDGET = Budget(demo_transitions=None, env_steps=200_000, expert_queries=50_000)


class TrainingError(ValueError):
    """Bad input to train/evaluate (settings, budgets, policy directory); one line each."""


def parse_assignments(pairs: list[str], option: str) -> dict[str, Any]:
    """``key=value`` pairs; values are read as YAML scalars or lists (``hidden=[64,64]``)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise TrainingError(f"{option}: expected key=value, got {pair!r}")
        try:
            out[key] = yaml.safe_load(text) if text else ""
        except yaml.YAMLError:
            raise TrainingError(f"{option} {key}: cannot read value {text!r}") from None
    return out


def method_settings(method: str, settings: dict[str, Any]) -> Any:
    """The method's config with ``settings`` applied, each checked against its default's type."""
    config_cls = agents.METHODS[method].Config
    defaults = {f.name: f.default for f in dataclasses.fields(config_cls)}
    for key, value in settings.items():
        if key not in defaults:
            raise TrainingError(f"--set {key}: {method} has no setting {key!r} "
                                f"(has: {', '.join(sorted(defaults)) or 'none'})")
        default = defaults[key]
        if isinstance(default, bool) or isinstance(value, bool):
            ok = isinstance(value, bool) and isinstance(default, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float))
            value = float(value) if ok else value
        elif isinstance(default, tuple):
            ok = isinstance(value, list) and all(isinstance(v, int) and v > 0 for v in value)
            value = tuple(value) if ok else value
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise TrainingError(f"--set {key}: expected {type(default).__name__} like "
                                f"{default!r}, got {value!r}")
        settings[key] = value
    try:
        return make_config(config_cls, settings)
    except (TypeError, ValueError) as err:
        raise TrainingError(f"--set: {err}") from None


def parse_budget(pairs: list[str]) -> Budget:
    values = parse_assignments(pairs, "--budget")
    budget = dataclasses.replace(DEFAULT_BUDGET)
    for key, value in values.items():
        if key not in {f.name for f in dataclasses.fields(Budget)}:
            raise TrainingError(f"--budget {key}: unknown resource (demo_transitions, "
                                f"env_steps, expert_queries)")
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < 0):
            raise TrainingError(f"--budget {key}: expected a whole number >= 0, got {value!r}")
        setattr(budget, key, value)
    return budget


def train(method: str, scenario_name: str, *, demos: Path, out: Path, seed: int,
          split: str = "train", settings: dict[str, Any] | None = None,
          budget: Budget | None = None, force: bool = False, progress=None) -> Agent:
    """Train ``method`` and save the policy directory atomically (``out`` replaced only with
    ``force``, and only once the new one is complete)."""
    config = method_settings(method, dict(settings or {}))
    out = Path(out)
    if out.exists() and not force:
        raise TrainingError(f"--out {out}: already exists (use --force to replace it)")
    scenario = envs.load_scenario(scenario_name)
    meta = datasets.check(Path(demos))
    if meta["scenario"]["name"] != scenario.name or meta["scenario"]["hash"] != scenario.hash:
        raise TrainingError(f"--demos {demos}: made from scenario {meta['scenario']['name']} "
                            f"{meta['scenario']['hash']}, not {scenario.name} {scenario.hash}")
    task = scenario_task(scenario, split=split, demonstrations=datasets.load(Path(demos)),
                         seed=seed, budget=budget or DEFAULT_BUDGET)
    agent = agents.METHODS[method](config, seed=seed)
    agent.train(task, progress=progress)
    agent.extra.setdefault("trained_on", {"scenario": scenario.name, "hash": scenario.hash,
                                          "split": split, "demos": str(demos),
                                          "demos_sha256": meta["files"]})
    agent.extra["budget"] = dataclasses.asdict(task.budget)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    agent.save(tmp)
    datasets.swap_into_place(tmp, out)
    return agent


def load_policy(directory: Path) -> Agent:
    try:
        return agents.load_agent(directory)
    except agents.AgentFileError as err:
        raise TrainingError(str(err)) from None


def _rollouts(env: envs.RoadmimicEnv, agent: Agent, *, episodes: int, seed: int
              ) -> tuple[Rollouts, Rollouts, np.ndarray]:
    """(learner rollouts with expert labels, expert rollouts, learner's actions on them)."""
    oracle = envs.expert_for(env)
    agent.bind(env)
    learner = collect(env, lambda obs, labels: agent.act(obs), episodes=episodes, seed=seed,
                      oracle=oracle, on_reset=agent.reset)
    predicted: list[np.ndarray] = []

    def expert_drives(obs, labels):
        mine = agent.act(obs)
        predicted.extend(np.asarray(mine[a]) for a in obs)
        return labels

    expert = collect(env, expert_drives, episodes=episodes, seed=seed, oracle=oracle,
                     on_reset=agent.reset)
    return learner, expert, np.asarray(predicted)


def evaluate(policy_dir: Path, scenario_name: str, *, split: str, episodes: int, seed: int
             ) -> dict[str, Any]:
    agent = load_policy(Path(policy_dir))
    scenario = envs.load_scenario(scenario_name)
    start = time.perf_counter()
    env = envs.make(scenario, split=split, seed=seed)
    space = env.action_space(env.possible_agents[0])
    if space != agent.action_space and agent.modules():
        env.close()
        raise TrainingError(f"{policy_dir}: policy acts in {agent.action_space}, scenario "
                            f"{scenario.name} in {space}")
    try:
        learner, expert, predicted = _rollouts(env, agent, episodes=episodes, seed=seed)
    finally:
        env.close()

    def rate(roll: Rollouts, reason: str) -> float:
        return float(np.mean([e == reason for e in roll.ends]))

    on_policy = actions_agree(learner.transitions.actions, learner.labels, space)
    off_policy = actions_agree(predicted, expert.transitions.actions, space)
    metrics = {
        "collision_rate": rate(learner, "collision"),
        "off_road_rate": rate(learner, "off_road"),
        "progress": float(np.mean(learner.distance) / max(np.mean(expert.distance), 1e-9)),
        "agreement_on_policy": float(on_policy.mean()),
        "agreement_expert_states": float(off_policy.mean()),
        "mean_return": float(np.mean(learner.returns)),
        "expert_collision_rate": rate(expert, "collision"),
        "agent_steps": learner.agent_steps,
        "expert_agent_steps": expert.agent_steps,
        "vehicles": len(learner.ends),
    }
    return {
        "schema_version": SCHEMA_VERSION, "method": agent.name, "policy_dir": str(policy_dir),
        "config": dataclasses.asdict(agent.config),
        "scenario": {"name": scenario.name, "hash": scenario.hash}, "split": split,
        "seed": seed, "episodes": episodes, "metrics": metrics,
        "training_usage": dataclasses.asdict(agent.usage),
        "wall_seconds": time.perf_counter() - start,
    }


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write atomically, so an interrupted run never leaves half a result."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)
