"""``roadmimic train`` and ``roadmimic evaluate``: fit a method on a scenario's demonstrations
(atomically saved policy directory), and measure a saved policy on one split with every metric of
``bench/scoring/evaluation.py``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from roadmimic import agents, envs
from roadmimic.agents.api import Agent, Budget
from roadmimic.agents.settings import make_config
from roadmimic.agents.tasks import scenario_task
from roadmimic.bench.scoring import evaluation
from roadmimic.core import outputs
from roadmimic.core.userinput import (
    Field,
    InputError,
    Problem,
    Validator,
    parse_scalar,
    read_json,
    to_json,
)
from roadmimic.data import datasets

SCHEMA_VERSION = 1
EVALUATION_KIND = "roadmimic.evaluation"
# What ``roadmimic train`` allows when no ``--budget`` is given.
DEFAULT_BUDGET = Budget(demo_transitions=None, env_steps=200_000, expert_queries=50_000)
# The most of a resource one run may be given: 1000x the standard board's largest tier (10^6
# env agent-steps), and about three days of one core's sampling at the ~4,350 agent-steps/s
# measured for GAIL on ring (README), so a run the sandbox's longest wall-clock limit (7 days)
# could finish. An expert query labels one visited agent-state and a demonstration row is one
# recorded agent-step, so the same cap bounds them.
MAX_BUDGET = 10**9
# A budget's resources: a whole number, or null for no limit
BUDGET: dict[str, Field] = {f.name: Field(int, "resource limit (null: none)", min=0,
                                          max=MAX_BUDGET)
                            for f in dataclasses.fields(Budget)}


class TrainingError(InputError):
    """Bad input to train/evaluate (settings, budgets, policy directory); one line each."""


def parse_assignments(pairs: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are read as YAML scalars or lists (``hidden=[64,64]``)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise TrainingError(Problem(f"expected key=value, got {pair!r}"))
        try:
            out[key] = parse_scalar(text, key)
        except InputError as err:
            raise TrainingError(Problem(f"cannot read value {text!r} ({err.entries[0].what})",
                                        key)) from None
    return out


def method_settings(method: str | type[Agent], settings: dict[str, Any]) -> Any:
    """The method's config with ``settings`` applied, each checked (agents/settings.py)."""
    agent_cls = agents.resolve_method(method) if isinstance(method, str) else method
    return make_config(agent_cls.Config, settings)


def make_budget(values: dict[str, Any]) -> Budget:
    """``DEFAULT_BUDGET`` with ``values`` (resource -> whole number or ``None``) applied."""
    v = Validator()
    v.mapping(values, BUDGET, partial=True)
    v.raise_problems(TrainingError)
    return dataclasses.replace(DEFAULT_BUDGET, **values)


def check_spent(agent_cls: type[Agent], budget: dict[str, Any], field: str = "budget") -> None:
    """A method that trains until a resource is spent (``Agent.spends``) needs a limit on it;
    ``TrainingError`` names ``field.resource`` before any work starts."""
    for resource in agent_cls.spends:
        if budget.get(resource) is None:
            raise TrainingError(Problem(f"{agent_cls.name} trains until its {resource} are "
                                        "spent: give a number, not null",
                                        f"{field}.{resource}"))


def train(method: str | type[Agent], scenario_name: str, *, demos: Path, out: Path, seed: int,
          split: str = "train", settings: dict[str, Any] | None = None,
          budget: Budget | None = None, force: bool = False, progress=None) -> Agent:
    """Train ``method`` and save the policy directory atomically (``out`` replaced only with
    ``force``, and only once the new one is complete)."""
    agent_cls = agents.resolve_method(method) if isinstance(method, str) else method
    try:
        config = method_settings(agent_cls, dict(settings or {}))
    except InputError as err:
        raise TrainingError.of(err, "settings") from None
    budget = budget or DEFAULT_BUDGET
    check_spent(agent_cls, dataclasses.asdict(budget))
    out = Path(out)
    outputs.check_output(out, kind="policy", force=force, inputs=[Path(demos)])
    scenario = envs.load_scenario(scenario_name)
    meta = datasets.check(Path(demos))
    if meta["scenario"]["name"] != scenario.name or meta["scenario"]["hash"] != scenario.hash:
        raise TrainingError(Problem(f"{demos}: made from scenario {meta['scenario']['name']} "
                                    f"{meta['scenario']['hash']}, not {scenario.name} "
                                    f"{scenario.hash}", "demos"))
    task = scenario_task(scenario, split=split, demonstrations=datasets.load(Path(demos)),
                         seed=seed, budget=budget)
    agent = agent_cls(config, seed=seed)
    agent.train(task, progress=progress)
    agent.extra.setdefault("trained_on", {"scenario": scenario.name, "hash": scenario.hash,
                                          "split": split, "demos": str(demos),
                                          "demos_sha256": meta["files"]})
    agent.extra["budget"] = dataclasses.asdict(task.budget)
    outputs.check_output(out, kind="policy", force=force)  # nothing new appeared meanwhile
    agent.save(out)  # an agent's own save takes the directory alone
    return agent


def evaluate(policy_dir: Path, scenario_name: str, *, split: str, episodes: int, seed: int,
             out: Path | None = None, agent_cls: type[Agent] | None = None) -> dict[str, Any]:
    """``roadmimic evaluate``: every metric of one split (bench/scoring/evaluation.py), written to
    ``out`` when given (which may replace only an earlier evaluation result). A policy of an
    agent that is not built in is rebuilt with ``agent_cls``, the caller's (``--agent``): the code
    to run is never looked up from what the policy directory says."""
    if out is not None:
        outputs.check_output(Path(out), replace_file=_is_evaluation(Path(out)),
                             inputs=[Path(policy_dir)])
    agent = load_policy(Path(policy_dir), agent_cls)
    scenario = envs.load_scenario(scenario_name)
    try:
        result = evaluation.evaluate_policy(agent, scenario, split=split, episodes=episodes,
                                            seed=seed)
    except evaluation.EvaluationError as err:
        raise TrainingError(Problem(f"{policy_dir}: {err}", "policy_dir")) from None
    report = {
        "schema_version": SCHEMA_VERSION, "kind": EVALUATION_KIND, "method": agent.name,
        "policy_dir": str(policy_dir), "config": dataclasses.asdict(agent.config),
        "scenario": {"name": scenario.name, "hash": scenario.hash},
        "training_usage": dataclasses.asdict(agent.usage), **result,
    }
    if out is not None:
        outputs.write_text(Path(out), to_json(report))  # atomic: never half a report
    return report


def load_policy(policy_dir: Path, agent_cls: type[Agent] | None = None) -> Agent:
    """``agents.load_agent``; a policy of an agent that is not built in only with ``agent_cls``
    of that name, the caller's (``--agent``): the code to run is never looked up from what the
    policy directory says."""
    saved = _saved_method(Path(policy_dir))
    if saved is not None and saved not in agents.METHODS and (
            agent_cls is None or agent_cls.name != saved):
        given = "" if agent_cls is None else f", not {agent_cls.name!r} ({agent_cls.__name__})"
        raise TrainingError(Problem(f"unknown method {saved!r}{given}: for a policy of your own "
                                    "agent, name the code that runs it, {} module:Class",
                                    "method", str(Path(policy_dir) / agents.CONFIG_FILE),
                                    ("agent",)))
    return agents.load_agent(Path(policy_dir), agent_cls)


def _saved_method(policy_dir: Path) -> str | None:
    """The method a policy directory's ``config.json`` names, if it reads (``load_agent`` checks
    the rest)."""
    try:
        saved = read_json(policy_dir / agents.CONFIG_FILE)
    except InputError:
        return None
    method = saved.get("method") if isinstance(saved, dict) else None
    return method if isinstance(method, str) else None


def _is_evaluation(path: Path) -> bool:
    """Is ``path`` a regular file holding an earlier ``evaluate`` result?"""
    if not path.is_file() or path.is_symlink():
        return False
    try:
        data = read_json(path, max_bytes=10_000_000)
    except InputError:
        return False
    # results written before they carried their kind have these keys
    return isinstance(data, dict) and (data.get("kind") == EVALUATION_KIND or {
        "schema_version", "method", "policy_dir", "metrics"} <= set(data))
