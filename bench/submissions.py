"""``roadmimic submit FILE.yaml`` and ``roadmimic verify DIR``.

A submission is a YAML file naming a method and how to build it — a built-in method with its
settings, or an agent class by entry point ``module:Class`` (an ``agents.Agent`` subclass) — and
the suite and seeds to run::

    name: bc-wide                 # the name on the board: lower case, digits, - and _
    authors: [Ada Lovelace]
    agent:
      method: bc                  # or   entry_point: my_package.agent:MyAgent
      settings: {hidden: [512, 512]}
    suite: quick
    seeds: 2                      # optional, default: the suite's

The file is read with ``yaml.safe_load`` and only ever as data: nothing in it is evaluated, and
no pickle is ever loaded (policies are safetensors + JSON). Submitting validates the file, runs
the public conformance check (``agents.testing.check_agent``) on the agent, runs the suite's grid
for it, copies the file to ``leaderboards/<suite>/submissions/`` and rebuilds the board.

``verify`` re-runs a seeded sample of a directory's runs from the specs recorded in their
RunResults and reports, per run, whether every metric reproduces.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from roadmimic import agents
from roadmimic.agents.data import datasets
from roadmimic.bench import runner
from roadmimic.bench.suites import REFERENCE_METHODS, Suite, SuiteError, load_suite
from roadmimic.bench.yamlfile import read_mapping

NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,39}$")
ENTRY_POINT = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
KNOWN_KEYS = {"name", "authors", "agent", "suite", "seeds", "description", "contact"}
# Metrics that measure the machine, not the method: left out of reproduction checks.
UNTIMED = ("wall_seconds", "train_seconds", "eval_seconds")


class SubmissionError(ValueError):
    """A submission file or directory that cannot be used; names the file and field."""


@dataclasses.dataclass(frozen=True)
class Submission:
    name: str
    authors: tuple[str, ...]
    agent: str  # built-in method name or entry point
    settings: dict[str, Any]
    suite: Suite
    seeds: int
    file: Path


def load_submission(path: str | Path) -> Submission:
    path = Path(path)
    where = f"{path.name}: "
    if path.suffix not in (".yaml", ".yml"):
        raise SubmissionError(f"{path}: expected a .yaml submission file")
    data = read_mapping(path, known=KNOWN_KEYS, error=SubmissionError)
    name = data.get("name")
    if not isinstance(name, str) or not NAME.match(name):
        raise SubmissionError(f"{where}name: expected lower-case letters, digits, - or _ "
                              f"(at most 40), got {name!r}")
    if name in agents.METHODS:
        raise SubmissionError(f"{where}name: {name!r} is a built-in method; pick a new name")
    authors = data.get("authors")
    if not (isinstance(authors, list) and authors
            and all(isinstance(a, str) and a.strip() for a in authors)):
        raise SubmissionError(f"{where}authors: expected a non-empty list of names")
    agent = data.get("agent")
    if not isinstance(agent, dict):
        raise SubmissionError(f"{where}agent: expected a mapping with method or entry_point")
    extra = sorted(set(agent) - {"method", "entry_point", "settings"})
    if extra:
        raise SubmissionError(f"{where}agent.{extra[0]}: unknown field "
                              f"(known: entry_point, method, settings)")
    if ("method" in agent) == ("entry_point" in agent):
        raise SubmissionError(f"{where}agent: give exactly one of method or entry_point")
    if "method" in agent:
        spec = agent["method"]
        if spec not in agents.METHODS:
            raise SubmissionError(f"{where}agent.method: unknown method {spec!r} "
                                  f"(known: {', '.join(agents.METHODS)})")
    else:
        spec = agent["entry_point"]
        if not isinstance(spec, str) or not ENTRY_POINT.match(spec):
            raise SubmissionError(f"{where}agent.entry_point: expected module:Class, got {spec!r}")
    settings = agent.get("settings", {})
    if not isinstance(settings, dict):
        raise SubmissionError(f"{where}agent.settings: expected a mapping")
    suite_name = data.get("suite")
    if not isinstance(suite_name, str):
        raise SubmissionError(f"{where}suite: expected a suite name, got {suite_name!r}")
    try:
        suite = load_suite(suite_name)
    except SuiteError as err:
        raise SubmissionError(f"{where}suite: {err}") from None
    seeds = data.get("seeds", suite.seeds)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 100:
        raise SubmissionError(f"{where}seeds: expected a whole number in 1..100, got {seeds!r}")
    try:
        agent_cls = agents.resolve_method(spec)
    except ValueError as err:
        raise SubmissionError(f"{where}agent.entry_point: {err}") from None
    from roadmimic.bench.training import TrainingError, method_settings

    try:
        method_settings(agent_cls, dict(settings))
    except TrainingError as err:
        raise SubmissionError(f"{where}agent.settings: {str(err).removeprefix('--set ')}") \
            from None
    return Submission(name=name, authors=tuple(authors), agent=spec, settings=dict(settings),
                      suite=suite, seeds=seeds, file=path)


def conformance(sub: Submission, work: Path) -> dict[str, Any]:
    """``check_agent`` on the suite's first scenario, with two demonstration episodes and a
    small budget: needs honoured, valid actions, seeded determinism, save/load equivalence."""
    from roadmimic.agents.api import Budget
    from roadmimic.agents.tasks import scenario_task
    from roadmimic.agents.testing import check_agent
    from roadmimic.bench.training import method_settings

    scenario = sub.suite.scenarios[0].name
    demos = work / "conformance-demos"
    datasets.generate(scenario, split="train", episodes=2, seed=sub.suite.demo_seed, out=demos,
                      force=True)
    data = datasets.load(demos)
    agent_cls = agents.resolve_method(sub.agent)
    config = method_settings(agent_cls, dict(sub.settings))

    def make_task():
        return scenario_task(scenario, demonstrations=data, seed=0,
                             budget=Budget(env_steps=2048, expert_queries=2048))

    try:
        return check_agent(lambda: agent_cls(config, seed=0), make_task, max_steps=50)
    except AssertionError as err:
        raise SubmissionError(f"{sub.file.name}: conformance check failed: {err}") from None


def submit(path: Path, *, out: Path | None = None, boards: Path = Path("leaderboards"),
           executor: str = "local", workers: int = 1, address: str | None = None,
           log=print) -> dict[str, Any]:
    from roadmimic.bench import leaderboard

    sub = load_submission(path)
    out = Path(out or Path("out") / "suites" / sub.suite.name)
    with tempfile.TemporaryDirectory() as tmp:
        report = conformance(sub, Path(tmp))
    log(f"{sub.name}: conformance check passed ({report['steps_checked']} steps checked)")
    specs = runner.plan(sub.suite, out, methods=[sub.name], seeds=sub.seeds,
                        agent_for={sub.name: sub.agent}, settings_for={sub.name: sub.settings},
                        submission=sub.name)
    board = boards / sub.suite.name
    if not ((board / "runs").is_dir() and any((board / "runs").glob("*__expert__*.json"))):
        # no board yet: the normalisation references run with the submission
        specs += runner.plan(sub.suite, out, methods=list(REFERENCE_METHODS))
    summary = runner.run_grid(sub.suite, specs, out, executor=executor, workers=workers,
                              address=address, log=log)
    if summary["failed"]:
        raise SubmissionError(f"{sub.file.name}: runs failed: {', '.join(summary['failed'])}; "
                              f"the board is unchanged")
    (board / "submissions").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(sub.file, board / "submissions" / f"{sub.name}.yaml")
    dirs = [d for d in (board / "runs", out / "runs") if d.is_dir()]
    results = leaderboard.build(sub.suite.name, dirs, board)
    return {"submission": sub.name, "board": str(board), "rank": results["ranks"].get(sub.name),
            **summary}


def _close(a: Any, b: Any, path: str = "") -> str | None:
    """The first path where two metric trees differ (floats to 1e-9 relative), else None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in UNTIMED:
                continue
            if k not in a or k not in b:
                return f"{path}{k}"
            diff = _close(a[k], b[k], f"{path}{k}.")
            if diff:
                return diff
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return path.rstrip(".")
        for i, (x, y) in enumerate(zip(a, b)):
            diff = _close(x, y, f"{path}{i}.")
            if diff:
                return diff
        return None
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) and (
                (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9,
                                                                  abs_tol=1e-12)):
            return None
        return path.rstrip(".")
    return None if a == b else path.rstrip(".")


def verify(directory: Path, *, sample: int = 2, seed: int = 0, log=print) -> dict[str, Any]:
    """Re-run ``sample`` runs (seeded choice) of a runs directory or board; compare metrics."""
    directory = Path(directory)
    runs_dir = directory / "runs" if (directory / "runs").is_dir() else directory
    files = sorted(runs_dir.glob("*.json"))
    if not files:
        raise SubmissionError(f"{directory}: no RunResult files (expected *.json or runs/*.json)")
    chosen = [files[i] for i in sorted(np.random.default_rng(seed).choice(
        len(files), size=min(sample, len(files)), replace=False))]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for path in chosen:
            try:
                result = json.loads(path.read_text())
                spec = runner.RunSpec.from_dict(result["spec"])
            except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as err:
                raise SubmissionError(f"{path}: not a RunResult with a spec ({err})") from None
            demos = Path(spec.demos)
            try:
                datasets.check(demos)
            except datasets.DatasetError:
                demos = Path(tmp) / "demos" / spec.scenario
                if not demos.exists():
                    log(f"{spec.run_id}: regenerating demonstrations ({spec.demo_episodes} "
                        f"episodes, seed {spec.demo_seed})")
                    datasets.generate(spec.scenario, split="train", episodes=spec.demo_episodes,
                                      seed=spec.demo_seed, out=demos)
            spec = dataclasses.replace(spec, demos=str(demos),
                                       policy_dir=str(Path(tmp) / "policies" / spec.run_id))
            again = runner.run_one(dataclasses.asdict(spec))
            diff = None
            recorded = result["provenance"].get("dataset_sha256")
            if recorded is not None and again["provenance"].get("dataset_sha256") != recorded:
                diff = "provenance.dataset_sha256"
            diff = diff or _close(result["splits"], again["splits"], "splits.")
            rows.append({"run_id": spec.run_id, "reproduced": diff is None,
                         "first_difference": diff})
            log(f"{spec.run_id}: " + ("reproduced" if diff is None else f"DIFFERS at {diff}"))
    return {"directory": str(directory), "checked": len(rows),
            "reproduced": sum(r["reproduced"] for r in rows), "runs": rows}
