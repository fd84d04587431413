"""What a grid runs: one ``RunSpec`` per (scenario, method, seed, tier), planned from a suite.

``plan`` expands a suite, or the slice of it a grid run in parts asks for (``methods``,
``seeds``, ``scenarios``, ``tiers``), into specs, scenario-major; ``result_path`` is where a
spec's RunResult lives under an output directory.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from roadmimic import agents
from roadmimic.bench.runs import results, suites
from roadmimic.bench.runs.suites import Suite
from roadmimic.core import outputs
from roadmimic.core.userinput import InputError, Problem, Validator


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything one run needs, as plain data (it crosses process and Ray boundaries)."""

    suite: str
    scenario: str
    method: str  # the name on the board
    agent: str  # a built-in method name or a submitted agent's entry point module:Class
    settings: dict[str, Any]
    seed: int
    splits: tuple[str, ...]
    eval_seeds: dict[str, int]
    eval_episodes: int
    horizons: tuple[float, ...]
    budget: dict[str, int | None]
    demos: str
    demo_episodes: int
    demo_seed: int
    policy_dir: str
    submission: str | None = None
    # transfer split key -> (target scenario, target split), see bench.runs.suites
    transfers: dict[str, tuple[str, str]] = dataclasses.field(default_factory=dict)
    tier: str | None = None  # the budget tier (bench.runs.suites.Tier) a tiered method runs at

    @property
    def run_id(self) -> str:
        return results.run_id(self.scenario, self.method, self.seed, self.tier)

    @classmethod
    def from_dict(cls, data: Any, where: str = "spec") -> RunSpec:
        """The spec ``data`` describes, checked against ``results.RUN_SPEC`` (``ResultError``)."""
        v = Validator(where)
        v.mapping(data, results.RUN_SPEC)
        v.raise_problems(results.ResultError)
        data = dict(data)
        data["splits"] = tuple(data["splits"])
        data["horizons"] = tuple(float(h) for h in data["horizons"])
        data["transfers"] = {k: tuple(v) for k, v in data.get("transfers", {}).items()}
        return cls(**data)


def sandboxed(spec: RunSpec) -> bool:
    """Does this run go through the sandbox? A submission's runs and any entry point do."""
    return spec.submission is not None or agents.is_entry_point(spec.agent)


def subset(given: str | Iterable[str], names: Iterable[str], what: str, suite: Suite,
           field: str) -> list[str]:
    """``given`` (names, or one string ``A,B``) as names of the suite's ``what``s; an
    ``InputError`` about parameter ``field`` names the first that is not one, or says that
    ``given`` names none."""
    names = list(names)
    parts = given.split(",") if isinstance(given, str) else list(given)
    chosen = [m.strip() for m in parts if m.strip()]
    unknown = [m for m in chosen if m not in names]
    if not chosen or unknown:
        raise InputError(Problem(f"{unknown[0] if unknown else given!r} is not a {what} of "
                                 f"suite {suite.name} (has: {', '.join(names) or 'none'})",
                                 field))
    return chosen


def plan(suite: Suite, out: Path, *, methods: str | Iterable[str] | None = None,
         seeds: int | None = None, scenarios: str | Iterable[str] | None = None,
         tiers: str | Iterable[str] | None = None, agent_for: dict[str, str] | None = None,
         settings_for: dict[str, dict[str, Any]] | None = None,
         submission: str | None = None) -> list[RunSpec]:
    """The suite's runs, scenario-major, or the slice of them that ``methods``, ``scenarios``
    and ``tiers`` name (each a subset of the suite's, ``subset``; the untiered methods run
    whatever ``tiers`` says) at ``seeds`` seeds each. ``agent_for`` maps extra board names to
    entry points (submissions); ``settings_for`` overrides the suite's per-method settings.
    With tiers, a method that uses the env runs once per tier, any other once
    (``suites.uses_tiers``); a submitted agent, whose needs are not read here (its code runs
    only in the sandbox), runs at every tier."""
    agent_for = dict(agent_for or {})
    chosen = (list(suite.methods) if methods is None
              else subset(methods, [*suite.methods, *agent_for], "method", suite, "methods"))
    at = (None if tiers is None
          else subset(tiers, [t.name for t in suite.tiers], "tier", suite, "tiers"))
    on = (None if scenarios is None
          else subset(scenarios, [sc.name for sc in suite.scenarios], "scenario", suite,
                      "scenarios"))
    settings_for = {**suite.settings, **(settings_for or {})}
    specs = []
    for sc in suite.scenarios:
        if on is not None and sc.name not in on:
            continue
        transfers = sc.transfer_splits()
        eval_seeds = {s: suite.eval_seed_for(sc.name, s) for s in sc.splits}
        eval_seeds.update({key: suite.eval_seed_for(*target) for key, target in transfers.items()})
        for method in chosen:
            tiered = suite.tiers and (method in agent_for
                                      or suites.uses_tiers(agents.METHODS[method].needs))
            levels = [t for t in suite.tiers if at is None or t.name in at] if tiered else [None]
            for tier, seed in itertools.product(levels, range(seeds if seeds is not None
                                                              else suite.seeds)):
                run = results.run_id(sc.name, method, seed, tier and tier.name)
                spec = RunSpec(
                    suite=suite.name, scenario=sc.name, method=method,
                    agent=agent_for.get(method, method),
                    settings=dict(settings_for.get(method, {})), seed=seed,
                    splits=sc.splits + tuple(transfers), eval_seeds=dict(eval_seeds),
                    transfers=dict(transfers),
                    eval_episodes=suite.eval_episodes, horizons=suite.horizons,
                    budget=dataclasses.asdict(suite.budget_at(tier)), tier=tier and tier.name,
                    demos=str(outputs.inside(out, "demos", sc.name)),
                    demo_episodes=suite.demo_episodes, demo_seed=suite.demo_seed,
                    policy_dir=str(outputs.inside(out, "policies", run)),
                    submission=submission)
                specs.append(spec)
    return specs


def result_path(out: Path, spec: RunSpec) -> Path:
    """Where the RunResult of ``spec`` lives under the output directory ``out``."""
    return outputs.inside(out, "runs", f"{spec.run_id}.json")
