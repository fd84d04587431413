"""``roadmimic train`` and ``roadmimic evaluate``: fit a method on a scenario's demonstrations
(atomically saved policy directory), and measure a saved policy on one split with every metric of
``bench/evaluation.py``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import Any

import yaml

from roadmimic import agents, envs
from roadmimic.agents.api import Agent, Budget, make_config
from roadmimic.agents.data import datasets
from roadmimic.agents.tasks import scenario_task
from roadmimic.bench import evaluation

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


def method_settings(method: str | type[Agent], settings: dict[str, Any]) -> Any:
    """The method's config with ``settings`` applied, each checked against its default's type."""
    agent_cls = agents.resolve_method(method) if isinstance(method, str) else method
    config_cls = agent_cls.Config
    method = agent_cls.name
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


def train(method: str | type[Agent], scenario_name: str, *, demos: Path, out: Path, seed: int,
          split: str = "train", settings: dict[str, Any] | None = None,
          budget: Budget | None = None, force: bool = False, progress=None) -> Agent:
    """Train ``method`` and save the policy directory atomically (``out`` replaced only with
    ``force``, and only once the new one is complete)."""
    agent_cls = agents.resolve_method(method) if isinstance(method, str) else method
    config = method_settings(agent_cls, dict(settings or {}))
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
    agent = agent_cls(config, seed=seed)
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


def evaluate(policy_dir: Path, scenario_name: str, *, split: str, episodes: int, seed: int
             ) -> dict[str, Any]:
    """``roadmimic evaluate``: every metric of one split (bench/evaluation.py)."""
    agent = load_policy(Path(policy_dir))
    scenario = envs.load_scenario(scenario_name)
    try:
        result = evaluation.evaluate_policy(agent, scenario, split=split, episodes=episodes,
                                            seed=seed)
    except evaluation.EvaluationError as err:
        raise TrainingError(f"{policy_dir}: {err}") from None
    return {
        "schema_version": SCHEMA_VERSION, "method": agent.name, "policy_dir": str(policy_dir),
        "config": dataclasses.asdict(agent.config),
        "scenario": {"name": scenario.name, "hash": scenario.hash},
        "training_usage": dataclasses.asdict(agent.usage), **result,
    }


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write atomically, so an interrupted run never leaves half a result."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)
