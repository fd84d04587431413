"""Benchmark suites: which scenarios, splits, methods and seeds one grid runs, and how.

A suite is a YAML file (``bench/suites/*.yaml``, or a path): ``smoke`` takes seconds and exists
for tests, ``quick`` runs every method on a few scenarios within 15 minutes on 2 cores, and
``standard`` is every scenario, every method and 5 seeds, for a workstation or a cluster.

Evaluation seeds are fixed per scenario and split (``evaluation.seed`` offset by a stable hash of
``scenario/split``) and are checked to be disjoint from the demonstration episodes' seeds, so the
learner is always measured on initial states it was not trained on.

Transfer (cross-simulator) shift: a scenario entry may name ``transfer`` targets, other scenarios
(``name`` or ``name/split``, default split ``train``) with the same observation and action spaces
(the resolved ``observation`` mapping and the action mode, bins or steering limit, and range all
equal). Each run of the entry is then also evaluated on every target, from the target's own
evaluation seeds, as an extra split ``transfer:<name>`` (``transfer:<name>/<split>``): a policy
trained on the SUMO ring driving highway-env's highway, say. It measures how much of what a method
learnt survives a change of simulator — car-following and lane-change dynamics, background drivers
and road all change at once — normalised like the target's own splits, since the references are
the expert and random driving the target.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from roadmimic import agents, envs
from roadmimic.agents.api import Budget
from roadmimic.bench.yamlfile import read_mapping
from roadmimic.envs import seeding
from roadmimic.envs.scenario import OBSERVATION_OPTIONS

SUITES_DIR = Path(__file__).with_name("suites")
# The normalisation references every board needs (bench/leaderboard.py): expert = 1, random = 0.
REFERENCE_METHODS = ("expert", "random")


class SuiteError(ValueError):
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

    def eval_seed_for(self, scenario: str, split: str) -> int:
        return seeding.evaluation_seed(self.eval_seed, scenario, split)


def available() -> list[str]:
    return sorted(p.stem for p in SUITES_DIR.glob("*.yaml"))


def _field(data: dict, key: str, kind: type | tuple[type, ...], where: str, *,
           default: Any = dataclasses.MISSING, minimum: float | None = None) -> Any:
    if key not in data:
        if default is dataclasses.MISSING:
            raise SuiteError(f"{where}{key}: missing")
        return default
    value = data[key]
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise SuiteError(f"{where}{key}: expected {_kind_name(kind)}, got {value!r}")
    if not isinstance(value, kind):
        raise SuiteError(f"{where}{key}: expected {_kind_name(kind)}, got {value!r}")
    if minimum is not None and value < minimum:
        raise SuiteError(f"{where}{key}: expected at least {minimum:g}, got {value!r}")
    return value


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {int: "a whole number", float: "a number", str: "text", list: "a list",
             dict: "a mapping"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


KNOWN_KEYS = {"name", "version", "description", "scenarios", "methods", "seeds",
              "demonstrations", "evaluation", "budget", "settings"}


def load_suite(name_or_path: str | Path) -> Suite:
    """Read and check a suite; raises ``SuiteError`` naming the file and field of any problem."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SUITES_DIR / f"{name_or_path}.yaml"
        if not path.is_file():
            raise SuiteError(f"suite {name_or_path!r}: no such suite (have: "
                             f"{', '.join(available())})")
    data = read_mapping(path, known=KNOWN_KEYS, error=SuiteError)
    where = f"{path.name}: "
    name = _field(data, "name", str, where)
    version = _field(data, "version", int, where, minimum=1)
    description = _field(data, "description", str, where, default="")

    scenarios = []
    raw_scenarios = _field(data, "scenarios", list, where)
    if not raw_scenarios:
        raise SuiteError(f"{where}scenarios: needs at least one scenario")
    for i, item in enumerate(raw_scenarios):
        at = f"{where}scenarios[{i}]."
        if isinstance(item, str):
            item = {"name": item}
        if not isinstance(item, dict):
            raise SuiteError(f"{at[:-1]}: expected a scenario name or a mapping")
        scenario_name = _field(item, "name", str, at)
        try:
            scenario = envs.load_scenario(scenario_name)
        except envs.ScenarioError as err:
            raise SuiteError(f"{at}name: {str(err).splitlines()[0]}") from None
        splits = tuple(_field(item, "splits", list, at, default=["train"]))
        for split in splits:
            if split not in scenario.splits:
                raise SuiteError(f"{at}splits: {scenario_name} has no split {split!r} "
                                 f"(has: {', '.join(scenario.splits)})")
        if "train" not in splits:
            raise SuiteError(f"{at}splits: must include train")
        scenarios.append(SuiteScenario(scenario.name, splits, _transfers(item, scenario, at)))

    methods = tuple(_field(data, "methods", list, where))
    for method in methods:
        if method not in agents.METHODS:
            raise SuiteError(f"{where}methods: unknown method {method!r} "
                             f"(known: {', '.join(agents.METHODS)})")
    for ref in REFERENCE_METHODS:
        if ref not in methods:
            raise SuiteError(f"{where}methods: must include {ref!r}, the normalisation reference")
    seeds = _field(data, "seeds", int, where, minimum=1)

    demos = _field(data, "demonstrations", dict, where)
    demo_episodes = _field(demos, "episodes", int, f"{where}demonstrations.", minimum=1)
    demo_seed = _field(demos, "seed", int, f"{where}demonstrations.", minimum=0)
    ev = _field(data, "evaluation", dict, where)
    eval_episodes = _field(ev, "episodes", int, f"{where}evaluation.", minimum=1)
    eval_seed = _field(ev, "seed", int, f"{where}evaluation.", minimum=0)
    horizons = _field(ev, "horizons", list, f"{where}evaluation.", default=[1, 2, 4, 8])
    if not horizons or not all(isinstance(h, (int, float)) and not isinstance(h, bool) and h > 0
                               for h in horizons):
        raise SuiteError(f"{where}evaluation.horizons: expected a list of seconds > 0, "
                         f"got {horizons!r}")

    raw_budget = _field(data, "budget", dict, where, default={})
    budget = dataclasses.replace(_default_budget())
    for key, value in raw_budget.items():
        if key not in {f.name for f in dataclasses.fields(Budget)}:
            raise SuiteError(f"{where}budget.{key}: unknown resource (demo_transitions, "
                             f"env_steps, expert_queries)")
        if value is not None:
            _field(raw_budget, key, int, f"{where}budget.", minimum=0)
        setattr(budget, key, value)

    settings = _field(data, "settings", dict, where, default={})
    for method, values in settings.items():
        if method not in methods:
            raise SuiteError(f"{where}settings.{method}: not one of this suite's methods")
        if not isinstance(values, dict):
            raise SuiteError(f"{where}settings.{method}: expected a mapping of settings")
        _check_settings(method, values, f"{where}settings.{method}")

    suite = Suite(name=name, version=version, description=description,
                  scenarios=tuple(scenarios), methods=methods, seeds=seeds,
                  demo_episodes=demo_episodes, demo_seed=demo_seed, eval_episodes=eval_episodes,
                  eval_seed=eval_seed, horizons=tuple(float(h) for h in horizons),
                  budget=budget, settings={k: dict(v) for k, v in settings.items()},
                  file=str(path))
    _check_seeds_disjoint(suite, where)
    return suite


def _spaces(cfg: dict[str, Any]) -> dict[str, Any]:
    """What fixes a split's observation and action spaces and their meaning (observation
    options that are off, or that a backend does not have, are no difference)."""
    action = cfg["action"]
    keys = ("mode", "accel_range") + (("accel_bins",) if action["mode"] == "accel_lane"
                                      else ("steer_max",))
    observation = {f"observation.{k}": v for k, v in cfg["observation"].items()
                   if not (k in OBSERVATION_OPTIONS and not v)}
    return {**observation, **{f"action.{k}": action[k] for k in keys}}


def _transfers(item: dict, scenario: envs.Scenario, at: str) -> tuple[tuple[str, str], ...]:
    """The entry's ``transfer`` targets, each checked to load and to share the spaces."""
    out: list[tuple[str, str]] = []
    for j, target in enumerate(_field(item, "transfer", list, at, default=[])):
        where = f"{at}transfer[{j}]"
        if not isinstance(target, str) or not target:
            raise SuiteError(f"{where}: expected a scenario name or name/split, got {target!r}")
        name, _, split = target.partition("/")
        split = split or "train"
        try:
            other = envs.load_scenario(name)
        except envs.ScenarioError as err:
            raise SuiteError(f"{where}: {str(err).splitlines()[0]}") from None
        if other.name == scenario.name:
            raise SuiteError(f"{where}: {name} is this entry's own scenario; list it in splits")
        if split not in other.splits:
            raise SuiteError(f"{where}: {name} has no split {split!r} "
                             f"(has: {', '.join(other.splits)})")
        mine, theirs = _spaces(scenario.config("train")), _spaces(other.config(split))
        differ = [k for k in dict.fromkeys([*mine, *theirs]) if mine.get(k) != theirs.get(k)]
        if differ:
            raise SuiteError(f"{where}: {name}/{split} has another {differ[0]} than "
                             f"{scenario.name} ({theirs.get(differ[0])!r}, not "
                             f"{mine.get(differ[0])!r}): a policy cannot move between them")
        if (other.name, split) in out:
            raise SuiteError(f"{where}: {target} is named twice")
        out.append((other.name, split))
    return tuple(out)


def _default_budget() -> Budget:
    from roadmimic.bench.training import (
        DEFAULT_BUDGET,  # training imports the agents; keep this lazy
    )

    return DEFAULT_BUDGET


def _check_settings(method: str, values: dict[str, Any], where: str) -> None:
    from roadmimic.bench.training import TrainingError, method_settings

    try:
        method_settings(method, dict(values))
    except TrainingError as err:
        raise SuiteError(f"{where}: {str(err).removeprefix('--set ')}") from None


def _check_seeds_disjoint(suite: Suite, where: str) -> None:
    demo = set(seeding.dataset_episode_seeds(suite.demo_seed, suite.demo_episodes))
    for sc in suite.scenarios:
        for name, split in [(sc.name, split) for split in sc.splits] + list(sc.transfers):
            clash = demo & set(seeding.rollout_episode_seeds(suite.eval_seed_for(name, split),
                                                             suite.eval_episodes))
            if clash:
                raise SuiteError(f"{where}evaluation.seed: {name}/{split} would evaluate on "
                                 f"demonstration episode seed {min(clash)}; pick another seed")
