"""Benchmark suites: which scenarios, splits, methods and seeds one grid runs, and how.

A suite is a YAML file (``bench/suites/*.yaml``, or a path): ``smoke`` takes seconds and exists
for tests, ``quick`` runs every method on a few scenarios within 15 minutes on 2 cores, and
``standard`` is every scenario, every method and 5 seeds, for a workstation or a cluster.

Evaluation seeds are fixed per scenario and split (``evaluation.seed`` offset by a stable hash of
``scenario/split``) and are checked to be disjoint from the demonstration episodes' seeds, so the
learner is always measured on initial states it was not trained on.

Budget tiers: a score means something only at a stated budget, so a suite may list ``tiers``
(``Tier``: a name, env agent-steps and expert queries, smallest first). A method that uses the env
(``uses_tiers``: DAgger and the RL-based methods) is run once per tier with that tier's env steps
and expert queries (``Suite.budget_at``); a method that does not (the baselines, BC) is run once
and counted in every tier. The board ranks within a tier, never across
(``bench.boards.scores.by_tier``).

Transfer (cross-simulator) shift: a scenario entry may name ``transfer`` targets, other scenarios
(``name`` or ``name/split``, default split ``train``) with the same observation and action spaces
(the resolved ``observation`` mapping and the action mode, bins or steering limit, and range all
equal). A policy keeps its sensors: the target is driven with the entry's observation options
(``transfer_scenario``; ``lane_neighbours`` of highway-env's highway switched on in the SUMO
target too), so that only the simulator, road and traffic change, not what the policy is shown.
Each run of the entry is then also evaluated on every target, from the target's own
evaluation seeds, as an extra split ``transfer:<name>`` (``transfer:<name>/<split>``): a policy
trained on the SUMO ring driving highway-env's highway, say. It measures how much of what a method
learnt survives a change of simulator — car-following and lane-change dynamics, background drivers
and road all change at once — normalised like the target's own splits, since the references are
the expert and random driving the target.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

from roadmimic import agents, envs
from roadmimic.agents import settings as method_settings
from roadmimic.agents.api import Budget
from roadmimic.bench.runs.training import BUDGET, DEFAULT_BUDGET, MAX_BUDGET
from roadmimic.core import seeding
from roadmimic.core.userinput import (
    NAME,
    NAME_RULE,
    Field,
    InputError,
    Problem,
    Validator,
    name_field,
    read_yaml,
)
from roadmimic.envs.scenario import OBSERVATION_OPTIONS

SUITES_DIR = Path(__file__).resolve().parent.parent / "suites"
# The normalisation references every board needs (bench/boards/scores.py): expert = 1, random = 0.
REFERENCE_METHODS = ("expert", "random")
MAX_SEEDS = 100
MAX_EPISODES = 10_000
# evaluation seeds are offset per scenario split by up to this (core.seeding.evaluation_seed)
EVAL_SEED_SPREAD = 100_000

# a transfer target: a scenario name, optionally /split
TRANSFER_TARGET = re.compile(rf"{NAME.pattern}(/{NAME.pattern})?")

# A suite file (docs/architecture.md#suites); settings are checked against each method's own
SUITE: dict[str, Field] = {
    "name": name_field("suite name", required=True),
    "version": Field(int, "suite version", required=True, min=1, max=10**6),
    "description": Field(str, "one-line summary", max_length=1000),
    "scenarios": Field(list, "scenario names, or {name, splits}", required=True, min_items=1,
                       max_items=100, items=Field(
                           (str, dict), "a scenario", required=True, pattern=NAME,
                           rule=NAME_RULE, schema={
                               "name": name_field("scenario name", required=True),
                               "splits": Field(list, "splits to evaluate on", min_items=1,
                                               max_items=32, unique=True,
                                               items=name_field("split", required=True)),
                               "transfer": Field(list, "other scenarios to evaluate on",
                                                 max_items=16, items=Field(
                                                     str, "a scenario name or name/split",
                                                     required=True, pattern=TRANSFER_TARGET,
                                                     rule="name or name/split"))})),
    "methods": Field(list, "methods", required=True, min_items=1, unique=True,
                     items=Field(str, "a method", required=True, choices=tuple(agents.METHODS))),
    "seeds": Field(int, "seeds per (scenario, method)", required=True, min=1, max=MAX_SEEDS),
    "demonstrations": Field(dict, "expert demonstrations", required=True, schema={
        "episodes": Field(int, "episodes", required=True, min=1, max=MAX_EPISODES),
        "seed": Field(int, "dataset seed", required=True, min=0, max=seeding.SEED_LIMIT)}),
    "evaluation": Field(dict, "evaluation", required=True, schema={
        "episodes": Field(int, "episodes per split", required=True, min=1, max=MAX_EPISODES),
        "seed": Field(int, "base evaluation seed", required=True, min=0,
                      max=seeding.SEED_LIMIT - EVAL_SEED_SPREAD),
        "horizons": Field(list, "compounding-error horizons [s]", min_items=1, max_items=32,
                          unique=True, items=Field((int, float), "a horizon [s]", required=True,
                                                   above=0, max=3600))}),
    "budget": Field(dict, "resources per run (null: no limit)", schema=BUDGET),
    "tiers": Field(list, "budget tiers the env-using methods are run and ranked at", min_items=1,
                   max_items=8, items=Field(dict, "a tier", required=True, schema={
                       "name": name_field("tier name", required=True),
                       "env_steps": Field(int, "env agent-steps", required=True, min=1,
                                          max=MAX_BUDGET),
                       "expert_queries": Field(int, "expert queries", required=True, min=0,
                                               max=MAX_BUDGET)})),
    "settings": Field(dict, "per-method settings", values=Field(dict, "settings")),
}


class SuiteError(InputError):
    """A suite file that cannot be used; the message names the file and the field."""


TRANSFER_PREFIX = "transfer:"


@dataclasses.dataclass(frozen=True)
class SuiteScenario:
    name: str
    splits: tuple[str, ...]
    transfers: tuple[tuple[str, str], ...] = ()  # (target scenario, target split)

    def transfer_splits(self) -> dict[str, tuple[str, str]]:
        """Split key of each transfer target -> (target scenario, target split)."""
        return {TRANSFER_PREFIX + (name if split == "train" else f"{name}/{split}"): (name, split)
                for name, split in self.transfers}


@dataclasses.dataclass(frozen=True)
class Tier:
    """A budget tier: the env agent-steps and expert queries a method that uses the env (RL
    methods, DAgger) trains with. A score means something only at a stated budget, so the board
    ranks within a tier; methods that never touch the env (baselines, BC) are run once and
    counted in every tier."""

    name: str
    env_steps: int
    expert_queries: int


@dataclasses.dataclass(frozen=True)
class Suite:
    name: str
    version: int
    description: str
    scenarios: tuple[SuiteScenario, ...]
    methods: tuple[str, ...]
    seeds: int
    demo_episodes: int
    demo_seed: int
    eval_episodes: int
    eval_seed: int
    horizons: tuple[float, ...]
    budget: Budget
    settings: dict[str, dict[str, Any]]  # per-method overrides of the method's defaults
    file: str
    tiers: tuple[Tier, ...] = ()  # none: one budget for every method

    def budget_at(self, tier: Tier | None) -> Budget:
        """The suite's budget, with ``tier``'s env steps and expert queries."""
        if tier is None:
            return self.budget
        return dataclasses.replace(self.budget, env_steps=tier.env_steps,
                                   expert_queries=tier.expert_queries)

    def eval_seed_for(self, scenario: str, split: str) -> int:
        return seeding.evaluation_seed(self.eval_seed, scenario, split)


def uses_tiers(needs: frozenset[str]) -> bool:
    """Is a method with these ``needs`` trained once per tier? Only the env-using ones spend a
    tier's budget (the expert baseline's ``expert_queries`` are acting, not training)."""
    return "env_access" in needs


def available() -> list[str]:
    return sorted(p.stem for p in SUITES_DIR.glob("*.yaml"))


def _own_name(path: Path, data: Any, v: Validator) -> None:
    """A suite file's name is its runs' and board's (``out/suites/NAME``, ``leaderboards/NAME``,
    every RunResult's ``suite``): a file of one's own named like a built-in suite would mix its
    runs with the built-in's, or replace them, so only the built-in file itself has that name."""
    name = data.get("name") if isinstance(data, dict) else None
    if not isinstance(name, str) or name not in available():
        return
    builtin = SUITES_DIR / f"{name}.yaml"
    try:
        same = path.resolve() == builtin.resolve()
    except OSError:
        same = False
    if not same:
        v.problem("name", f"{name!r} is the name of the built-in suite {builtin}; a suite "
                          "file of your own needs a name of its own (its runs and board go by it)")


def load_suite(name_or_path: str | Path) -> Suite:
    """Read and check a suite; raises ``SuiteError`` naming the file, line and field of every
    problem."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SUITES_DIR / f"{name_or_path}.yaml"
        if not NAME.fullmatch(str(name_or_path)) or not path.is_file():
            raise SuiteError(Problem(f"no such suite (have: {', '.join(available())})",
                                     where=f"suite {str(name_or_path)!r}"))
    data, lines = read_yaml(path, error=SuiteError)
    v = Validator(str(path), lines)
    v.mapping(data, SUITE)
    v.raise_problems(SuiteError)

    scenarios = []
    for i, item in enumerate(data["scenarios"]):
        item = {"name": item} if isinstance(item, str) else item
        at = f"scenarios[{i}]"
        try:
            scenario = envs.load_scenario(item["name"])
        except envs.ScenarioError as err:
            v.problem(f"{at}.name", err.entries[0].what)
            continue
        splits = tuple(item.get("splits") or ["train"])
        for split in splits:
            if split not in scenario.splits:
                v.problem(f"{at}.splits", f"{scenario.name} has no split {split!r} "
                                          f"(has: {', '.join(scenario.splits)})")
        if "train" not in splits:
            v.problem(f"{at}.splits", "must include train")
        if any(sc.name == scenario.name for sc in scenarios):
            v.problem(f"{at}.name", f"{scenario.name!r} appears twice")
        scenarios.append(SuiteScenario(scenario.name, splits,
                                       _transfers(item, scenario, f"{at}.transfer", v)))
    methods = tuple(data["methods"])
    for ref in REFERENCE_METHODS:
        if ref not in methods:
            v.problem("methods", f"must include {ref!r}, the normalisation reference")
    settings = data.get("settings") or {}
    for method, values in settings.items():
        if method not in methods:
            v.problem(f"settings.{method}", "not one of this suite's methods")
        else:
            method_settings.check(agents.METHODS[method].Config, values, v, f"settings.{method}")
    tiers = tuple(Tier(**t) for t in data.get("tiers") or [])
    for i, tier in enumerate(tiers):
        if tier.name in [t.name for t in tiers[:i]]:
            v.problem(f"tiers[{i}].name", f"{tier.name!r} appears twice")
        elif i and tier.env_steps <= tiers[i - 1].env_steps:
            v.problem(f"tiers[{i}].env_steps", "tiers are listed from the smallest budget up")
    _check_spent_budgets(methods, data.get("budget") or {}, bool(tiers), v)
    _own_name(path, data, v)  # after the others: an edited copy hears of its other problems too
    v.raise_problems(SuiteError)

    ev = data["evaluation"]
    suite = Suite(name=data["name"], version=data["version"],
                  description=data.get("description") or "", scenarios=tuple(scenarios),
                  methods=methods, seeds=data["seeds"],
                  demo_episodes=data["demonstrations"]["episodes"],
                  demo_seed=data["demonstrations"]["seed"], eval_episodes=ev["episodes"],
                  eval_seed=ev["seed"],
                  horizons=tuple(float(h) for h in ev.get("horizons") or [1, 2, 4, 8]),
                  budget=dataclasses.replace(DEFAULT_BUDGET, **(data.get("budget") or {})),
                  settings={k: dict(v) for k, v in settings.items()}, file=str(path),
                  tiers=tiers)
    _check_seeds_disjoint(suite, v)
    return suite


def _check_spent_budgets(methods: tuple[str, ...], budget: dict[str, Any], tiered: bool,
                         v: Validator) -> None:
    """A method that trains until a resource is spent (``Agent.spends``) needs a limit on it:
    refused here, before demonstrations and reference runs are made. A tier sets env steps and
    expert queries for the methods that use the env (``uses_tiers``)."""
    limits = {**dataclasses.asdict(DEFAULT_BUDGET), **budget}
    for method in methods:
        cls = agents.METHODS[method]
        from_tier = ("env_steps", "expert_queries") if tiered and uses_tiers(cls.needs) else ()
        for resource in cls.spends:
            if resource not in from_tier and limits.get(resource) is None:
                v.problem(f"budget.{resource}", f"{method} trains until its {resource} are "
                                                "spent: give a number, not null")


def _spaces(cfg: dict[str, Any]) -> dict[str, Any]:
    """What fixes a split's observation and action spaces and their meaning (observation
    options that are off, or that a backend does not have, are no difference)."""
    action = cfg["action"]
    keys = ("mode", "accel_range") + (("accel_bins",) if action["mode"] == "accel_lane"
                                      else ("steer_max",))
    observation = {f"observation.{k}": v for k, v in cfg["observation"].items()
                   if not (k in OBSERVATION_OPTIONS and not v)}
    return {**observation, **{f"action.{k}": action[k] for k in keys}}


def _transfers(item: dict, scenario: envs.Scenario, at: str, v: Validator
               ) -> tuple[tuple[str, str], ...]:
    """The entry's ``transfer`` targets, each checked to load and to share the spaces."""
    out: list[tuple[str, str]] = []
    for j, target in enumerate(item.get("transfer") or []):
        where = f"{at}[{j}]"
        name, _, split = target.partition("/")
        split = split or "train"
        try:
            other = transfer_scenario(scenario, name)
        except envs.ScenarioError as err:
            v.problem(where, err.entries[0].what)
            continue
        if other.name == scenario.name:
            v.problem(where, f"{name} is this entry's own scenario; list it in splits")
        elif split not in other.splits:
            v.problem(where, f"{name} has no split {split!r} (has: {', '.join(other.splits)})")
        elif (other.name, split) in out:
            v.problem(where, f"{target} is named twice")
        else:
            mine, theirs = _spaces(scenario.config("train")), _spaces(other.config(split))
            differ = [k for k in dict.fromkeys([*mine, *theirs]) if mine.get(k) != theirs.get(k)]
            if differ:
                v.problem(where, f"{name}/{split} has another {differ[0]} than {scenario.name} "
                                 f"({theirs.get(differ[0])!r}, not {mine.get(differ[0])!r}): "
                                 "a policy cannot move between them")
            else:
                out.append((other.name, split))
    return tuple(out)


def sensors(scenario: envs.Scenario) -> dict[str, bool]:
    """The observation options ``scenario``'s policies are trained with, on or off."""
    observation = scenario.config("train")["observation"]
    return {k: bool(observation.get(k)) for k in OBSERVATION_OPTIONS}


def transfer_scenario(source: envs.Scenario, target: str) -> envs.Scenario:
    """Transfer target ``target`` as a policy of ``source`` drives it: with ``source``'s
    observation options (a policy keeps its sensors across simulators)."""
    plain = envs.load_scenario(target)
    differ = {k: on for (k, on), theirs in zip(sensors(source).items(),
                                               sensors(plain).values()) if on != theirs}
    return envs.load_scenario(target, observation=differ) if differ else plain


def _check_seeds_disjoint(suite: Suite, v: Validator) -> None:
    demo = set(seeding.dataset_episode_seeds(suite.demo_seed, suite.demo_episodes))
    for sc in suite.scenarios:
        for name, split in [(sc.name, split) for split in sc.splits] + list(sc.transfers):
            clash = demo & set(seeding.rollout_episode_seeds(suite.eval_seed_for(name, split),
                                                             suite.eval_episodes))
            if clash:
                v.problem("evaluation.seed", f"{name}/{split} would evaluate on "
                                             f"demonstration episode seed {min(clash)}; pick "
                                             "another seed")
    v.raise_problems(SuiteError)
