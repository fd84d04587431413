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

The file is read by the strict reader of ``core.userinput`` and only ever as data: nothing in it
is evaluated, and no pickle is ever loaded (policies are safetensors + JSON). Submitting validates
the file (``SUBMISSION``), runs the public conformance check (``agents.testing.check_agent``) on the
agent and then the suite's grid for it — both in the sandbox (bench/grid/sandbox.py), with a
wall-clock and a memory limit, since the agent's code is a stranger's — and, only when every run
succeeded, rebuilds the board with the submission file in it (``leaderboard.update``): the board
changes whole or not at all.

``verify`` re-runs a seeded sample of a directory's runs from the specs recorded in their
RunResults and reports, per run, whether every metric reproduces. It never imports code a
RunResult names: a run of a submitted agent is re-run only with the code the user names
(``agent="module:Class"``, ``verify --agent``), in the sandbox.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from roadmimic import agents
from roadmimic.agents import settings as method_settings
from roadmimic.bench.grid import runner, sandbox
from roadmimic.bench.grid.specs import RunSpec, plan
from roadmimic.bench.runs import results
from roadmimic.bench.runs.suites import MAX_SEEDS, REFERENCE_METHODS, Suite, SuiteError, load_suite
from roadmimic.core import numerics, outputs
from roadmimic.core.userinput import (
    Field,
    InputError,
    Problem,
    Validator,
    name_field,
    read_yaml,
)
from roadmimic.data import datasets

# Metrics that measure the machine, not the method, and what a result records of the scenario
# it was made on (a transfer split's hash, which results made before it lack; resume.finished
# reads it): left out of reproduction checks, which compare figures.
NOT_FIGURES = ("wall_seconds", "train_seconds", "eval_seconds", "scenario_hash")

SUBMISSION: dict[str, Field] = {
    "name": name_field("the name on the board", required=True),
    "authors": Field(list, "authors", required=True, min_items=1, max_items=100,
                     items=Field(str, "an author", required=True, max_length=200,
                                 pattern=re.compile(r"[^\n]*\S[^\n]*"), rule="a name")),
    "agent": Field(dict, "the agent: method or entry_point, and settings", required=True,
                   schema={
                       "method": Field(str, "a built-in method", choices=tuple(agents.METHODS)),
                       "entry_point": Field(str, "an agents.Agent subclass",
                                            pattern=agents.ENTRY_POINT, rule="module:Class",
                                            max_length=300),
                       "settings": Field(dict, "the agent's settings")}),
    "suite": name_field("the suite to run", required=True),
    "seeds": Field(int, "seeds per scenario (default: the suite's)", min=1, max=MAX_SEEDS),
    "description": Field(str, "what the method is", max_length=2000),
    "contact": Field(str, "how to reach the authors", max_length=200),
}


class SubmissionError(InputError):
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
    """Read and check a submission file, without running any of it: an entry point's settings
    are checked by the conformance check, in the sandbox."""
    path = Path(path)
    if path.suffix not in (".yaml", ".yml"):
        raise SubmissionError(Problem("expected a .yaml submission file", where=str(path)))
    data, lines = read_yaml(path, error=SubmissionError)
    v = Validator(str(path), lines)
    v.mapping(data, SUBMISSION)
    v.raise_problems(SubmissionError)
    if data["name"] in agents.METHODS:
        v.problem("name", f"{data['name']!r} is a built-in method; pick a new name")
    agent = data["agent"]
    given = [key for key in ("method", "entry_point") if agent.get(key) is not None]
    if len(given) != 1:  # null counts as not given
        v.problem("agent", "give exactly one of method or entry_point")
    v.raise_problems(SubmissionError)
    settings = agent.get("settings") or {}
    if agent.get("method") is not None:
        method_settings.check(agents.METHODS[agent["method"]].Config, settings, v,
                              "agent.settings")
    try:
        suite = load_suite(data["suite"])
    except SuiteError as err:
        v.problem("suite", err.entries[0].render())
        suite = None
    if suite is not None and agent.get("method") is not None:
        # a submission runs at every tier (specs.plan), else at the suite's budget
        budget = suite.budget_at(suite.tiers[0]) if suite.tiers else suite.budget
        for resource in agents.METHODS[agent["method"]].spends:
            if getattr(budget, resource) is None:
                v.problem("agent.method", f"{agent['method']} trains until its {resource} are "
                                          f"spent, and suite {suite.name} sets no limit on them")
    v.raise_problems(SubmissionError)
    return Submission(name=data["name"], authors=tuple(data["authors"]),
                      agent=agent.get("method") or agent["entry_point"], settings=dict(settings),
                      suite=suite, seeds=data.get("seeds") or suite.seeds, file=path)


def conformance(sub: Submission, *, limits: sandbox.Limits = sandbox.DEFAULT_LIMITS
                ) -> dict[str, Any]:
    """The conformance check of the submitted agent, in the sandbox, on the suite's first
    scenario with two demonstration episodes (made here, by our own code)."""
    scenario = sub.suite.scenarios[0].name
    scratch = outputs.scratch_dir("conformance")
    try:
        demos = scratch / "demos"
        datasets.generate(scenario, split="train", episodes=2, seed=sub.suite.demo_seed,
                          out=demos, max_failure=datasets.EXPERT_FAILURE_LIMIT)
        return sandbox.run("conformance", {"agent": sub.agent, "settings": sub.settings,
                                           "scenario": scenario, "demos": str(demos)},
                           limits=limits)
    except sandbox.AgentFailure as err:
        raise SubmissionError(Problem(f"conformance check failed: {err}", "agent",
                                      str(sub.file))) from None
    finally:
        outputs.release_scratch(scratch)


COMPARE_WITH = ("bc",)  # the built-in learners a first submission to a board runs beside it


def submit(path: Path, *, out: Path | None = None, boards: Path = Path("leaderboards"),
           executor: str = "local", workers: int = 1, address: str | None = None,
           limits: sandbox.Limits = sandbox.DEFAULT_LIMITS, log=print) -> dict[str, Any]:
    """Check, run and add a submission to its suite's board (module docstring)."""
    from roadmimic.bench.boards import leaderboard

    sub = load_submission(path)
    out = Path(out or Path("out") / "suites" / sub.suite.name)
    board = outputs.inside(boards, sub.suite.name)
    report = conformance(sub, limits=limits)
    log(f"{sub.name}: conformance check passed ({report['steps_checked']} steps checked)")
    specs = plan(sub.suite, out, methods=[sub.name], seeds=sub.seeds,
                 agent_for={sub.name: sub.agent}, settings_for={sub.name: sub.settings},
                 submission=sub.name)
    if not ((board / "runs").is_dir() and any((board / "runs").glob("*__expert__*.json"))):
        # no board yet: the normalisation references run with the submission, and a learner
        # of the suite's (COMPARE_WITH) so that the submitter sees one to compare against
        specs += plan(sub.suite, out, methods=[*REFERENCE_METHODS, *(
            m for m in COMPARE_WITH if m in sub.suite.methods and m != sub.name)])
    summary = runner.run_grid(sub.suite, specs, out, executor=executor, workers=workers,
                              address=address, limits=limits, log=log)
    if summary["failed"]:
        first, reason = next(iter(summary["failed"].items()))
        raise SubmissionError(Problem(f"{len(summary['failed'])} run(s) failed, the board is "
                                      f"unchanged; {first}: {reason}", where=str(sub.file)))
    built = leaderboard.update(sub.suite.name, board, Path(summary["runs_dir"]),
                               submission=(sub.name, sub.file))
    return {"submission": sub.name, "board": str(board), "rank": built["ranks"].get(sub.name),
            **summary}


def _close(a: Any, b: Any, path: str = "") -> str | None:
    """The first path where two metric trees differ (floats to 1e-9 relative), else None. An
    undefined figure is ``null`` in a file and ``NaN`` in memory: the same."""
    a, b = (math.nan if x is None else x for x in (a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in NOT_FIGURES:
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


def _rerun(spec: RunSpec, limits: sandbox.Limits) -> dict[str, Any]:
    """One run made again in the sandbox, with ``limits``, whoever's code it runs: the spec is
    a stranger's, and a built-in method's settings inside their bounds can still take days.
    The answer is checked as a RunResult, and must be of this spec."""
    data = dataclasses.asdict(spec)
    answer = sandbox.run("run", data, limits=limits)
    result = results.check_run(answer, f"the sandbox's answer for {spec.run_id}")
    if result["spec"] != json.loads(json.dumps(data)):
        raise sandbox.AgentFailure(f"{spec.run_id}: the answer is for another run")
    return result


def verify(directory: Path, *, sample: int = 2, seed: int = 0, agent: str | None = None,
           limits: sandbox.Limits = sandbox.DEFAULT_LIMITS, log=print) -> dict[str, Any]:
    """Re-run ``sample`` runs (seeded choice) of a runs directory or board; compare metrics.

    Every run is made again in the sandbox with ``limits`` (a built-in method's too: its
    settings and budget are the RunResult's). Demonstrations are regenerated from each spec's
    episodes and seed (the dataset's sha256 must match the recorded one); a run of a submitted
    agent is re-run with ``agent``, the entry point the user names, and is refused without it."""
    directory = Path(directory)
    if agent is not None and not agents.is_entry_point(agent):
        raise SubmissionError(Problem(f"expected module:Class, got {agent!r}", "agent"))
    runs_dir = directory / "runs" if (directory / "runs").is_dir() else directory
    files = sorted(f for f in runs_dir.glob("*.json") if f.is_file())
    if not files:
        raise SubmissionError(Problem("no RunResult files (expected *.json or runs/*.json)",
                                      where=str(directory)))
    chosen = [files[i] for i in sorted(np.random.default_rng(seed).choice(
        len(files), size=min(sample, len(files)), replace=False))]
    checked = []
    for path in chosen:  # every chosen file is checked before anything runs
        result = results.load_run(path)
        spec = RunSpec.from_dict(result["spec"], f"{path}: spec")
        if agents.is_entry_point(spec.agent):
            if agent is None:
                raise SubmissionError(Problem(
                    f"names code to run ({spec.agent}); verify runs only code you name "
                    "yourself ({} module:Class)", "spec.agent", str(path), mentions=("agent",)))
            spec = dataclasses.replace(spec, agent=agent)
        checked.append((result, spec))
    rows = []
    scratch = outputs.scratch_dir("verify")
    try:
        for result, spec in checked:
            demos = outputs.inside(scratch, "demos",
                                   f"{spec.scenario}-{spec.demo_episodes}-{spec.demo_seed}")
            if not demos.exists():
                log(f"{spec.run_id}: regenerating demonstrations ({spec.demo_episodes} "
                    f"episodes, seed {spec.demo_seed})")
                datasets.generate(spec.scenario, split="train", episodes=spec.demo_episodes,
                                  seed=spec.demo_seed, out=demos,
                                  max_failure=datasets.EXPERT_FAILURE_LIMIT)
            spec = dataclasses.replace(spec, demos=str(demos),
                                       policy_dir=str(outputs.inside(scratch, "policies",
                                                                     spec.run_id)))
            try:
                again = _rerun(spec, limits)
            except sandbox.AgentFailure as err:
                diff = f"failed: {err}"
            else:
                diff = None
                recorded = result["provenance"].get("dataset_sha256")
                if recorded is not None and again["provenance"].get("dataset_sha256") != recorded:
                    diff = "provenance.dataset_sha256"
                diff = diff or _close(result["splits"], again["splits"], "splits.")
                made_on = result["provenance"].get("numerics")
                if diff and made_on != numerics.platform():  # its kernels round otherwise
                    diff += (" (made on another numeric platform: "
                             f"{made_on or 'not recorded'}; core/numerics.py)")
            rows.append({"run_id": spec.run_id, "reproduced": diff is None,
                         "first_difference": diff})
            log(f"{spec.run_id}: " + ("reproduced" if diff is None else f"DIFFERS at {diff}"))
    finally:
        outputs.release_scratch(scratch)
    return {"directory": str(directory), "checked": len(rows),
            "reproduced": sum(r["reproduced"] for r in rows), "runs": rows}
