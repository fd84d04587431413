"""``roadmimic run``: a suite's grid of runs — demonstrations, training, evaluation — each run's
RunResult JSON written atomically, so an interrupted grid (even ``kill -9``) resumes where it
stopped with nothing lost or duplicated. This module orchestrates (``run_grid``); the ideas it
puts together live beside it: what to run (``specs``: ``RunSpec``, ``plan``), one run
(``run``: ``run_one``), the executors (``executors``), what an output directory already holds
(``resume``) and the ``--within`` time budget (``time_budget``).

One run = (scenario, method, seed). Runs are independent, so they go to an executor: ``local``
(spawned processes, each its own simulator, as libsumo needs) or ``ray`` (a task per run on
``ray.init(address=...)``; a local cluster when no address is given). Both call ``run_one`` on a
plain-dict ``RunSpec`` and return the RunResult to the driver, which alone writes result files,
so the two executors give the same files.

Layout under ``--out`` (default ``out/suites/<suite>``): ``demos/<scenario>/`` (one expert
dataset per scenario), ``policies/<run id>/`` (safetensors + JSON), ``runs/<run id>.json``, and
``.scratch/`` (simulator and sandbox working files). One grid at a time writes into an output
directory (``core.outputs.lock``); at start it removes the temporaries of killed runs, never those
of a live one. Worker processes die with the driver. A submitted agent's runs go through the
sandbox (bench/grid/sandbox.py), with its time and memory limits; a run that fails there is a failed
run with its one-line reason.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from roadmimic import envs
from roadmimic.bench.grid import sandbox
from roadmimic.bench.grid.executors import executor_for
from roadmimic.bench.grid.resume import current_demos, finished, kept_training
from roadmimic.bench.grid.run import make_demos, run_one
from roadmimic.bench.grid.specs import RunSpec, result_path, sandboxed
from roadmimic.bench.grid.time_budget import Estimates, feed
from roadmimic.bench.runs import results, suites
from roadmimic.bench.runs.suites import Suite
from roadmimic.core import outputs
from roadmimic.core.userinput import InputError, Problem


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """One grid task (``{"spec": ..., "limits": ...}``): ``run_one`` here, or in the sandbox for a
    submitted agent (``sandboxed``), whose answer is checked as a RunResult."""
    spec = RunSpec.from_dict(task["spec"])
    if not sandboxed(spec) or sandbox.inside():
        return run_one(task["spec"], task.get("kept"))
    answer = sandbox.run("run", task["spec"], limits=sandbox.Limits(**task["limits"]))
    result = results.check_run(answer, f"the sandbox's answer for {spec.run_id}")
    if result["spec"] != json.loads(json.dumps(task["spec"])):
        raise sandbox.AgentFailure(f"{spec.run_id}: the answer is for another run")
    return result


def run_grid(suite: Suite, specs: list[RunSpec], out: Path, *, executor: str = "local",
             workers: int = 1, address: str | None = None,
             limits: sandbox.Limits = sandbox.DEFAULT_LIMITS, within: float | None = None,
             log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run every spec not yet finished, holding ``out``'s lock; returns counts and wall time,
    the one-line reason of each failed run, and the runs ``left`` unstarted: with ``within``
    (seconds), a run starts only if it is expected to end within that long of the grid's start
    (``time_budget.feed``), so a grid run in parts stops with no run cut off."""
    out = Path(out)
    with outputs.lock(out, f"roadmimic grid {suite.name}"):
        # the workers' working files (the simulators') stay in the output directory
        scratch = {outputs.SCRATCH_ENV: str(out / ".scratch")}
        previous = {key: os.environ.get(key) for key in scratch}
        os.environ.update(scratch)
        try:
            return _run_grid(suite, specs, out, executor, workers, address, limits, within, log)
        finally:
            for key, value in previous.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


def _run_grid(suite: Suite, specs: list[RunSpec], out: Path, executor: str, workers: int,
              address: str | None, limits: sandbox.Limits, within: float | None,
              log: Callable[[str], None]) -> dict[str, Any]:
    start = time.perf_counter()
    for sub in ("runs", "policies", "demos", ".scratch"):
        try:
            (out / sub).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise outputs.OutputError(Problem(f"{out / sub}: cannot write there: "
                                              f"{exc.strerror}", "out")) from None
        outputs.sweep(out / sub)  # what killed runs left half-written
    run = executor_for(executor, workers, address)

    # a scenario edited since (another hash), its own or a transfer split's, makes its runs stale
    scenarios = {name: envs.load_scenario(name) for name in {s.scenario for s in specs}}
    moved: dict[tuple[str, str], envs.Scenario] = {}  # (scenario, transfer target) -> target
    for s in specs:
        for target, _ in s.transfers.values():
            if (s.scenario, target) not in moved:
                moved[s.scenario, target] = suites.transfer_scenario(scenarios[s.scenario],
                                                                     target)
    def transfers_of(s: RunSpec) -> dict[str, envs.Scenario]:
        return {split: moved[(s.scenario, target)] for split, (target, _) in s.transfers.items()}

    todo = [s for s in specs
            if not finished(result_path(out, s), s, scenarios[s.scenario], transfers_of(s))]
    kept = {s.run_id: k for s in todo if (k := kept_training(
        result_path(out, s), s, scenarios[s.scenario], transfers_of(s))) is not None}
    skipped = len(specs) - len(todo)
    remeasure = f", {len(kept)} of them measured again from their kept policies" if kept else ""
    log(f"{suite.name}: {len(specs)} runs, {skipped} already finished, {len(todo)} to run"
        f"{remeasure} "
        f"({executor} executor, {workers} worker{'s' if workers != 1 else ''})")

    needed = sorted({s.scenario for s in todo})
    demo_tasks = []
    for name in needed:
        path = out / "demos" / name
        if not current_demos(path, scenarios[name].hash, suite):
            demo_tasks.append({"scenario": name, "episodes": suite.demo_episodes,
                               "seed": suite.demo_seed, "out": str(path)})
    if demo_tasks:
        log(f"demonstrations: {len(demo_tasks)} scenario(s), {suite.demo_episodes} episodes each")
        for task, _, error in run(make_demos, demo_tasks):
            if isinstance(error, InputError):  # a scenario's expert that fails: one line, exit 2
                raise error
            if error is not None:
                raise RuntimeError(f"demos {task['scenario']}: {error}") from error
            log(f"  demos {task['scenario']}: {task['out']}")

    done = again = 0
    failed: dict[str, str] = {}
    # the runs measured again from kept policies first: minutes each, and a policy may not
    # outlive the machine it is on
    tasks = [{"spec": dataclasses.asdict(s), "limits": dataclasses.asdict(limits),
              **({"kept": kept[s.run_id]} if s.run_id in kept else {})}
             for s in sorted(todo, key=lambda s: s.run_id not in kept)]
    estimates = Estimates.of(out / "runs") if within is not None else Estimates()
    left: list[dict] = []
    chosen = feed(tasks, estimates, None if within is None else start + within, left)
    for task, result, error in run(run_task, chosen):
        spec = RunSpec.from_dict(task["spec"])
        if error is not None:
            reason = str(error) if isinstance(error, sandbox.AgentFailure | InputError) \
                else f"{type(error).__name__}: {error}"
            failed[spec.run_id] = reason.splitlines()[0] if reason else type(error).__name__
            log(f"[failed] {spec.run_id}: {failed[spec.run_id]}")
            continue
        results.write_run(result_path(out, spec), result)
        if "kept" in task:
            again += 1
        else:  # a measurement alone says nothing of training's time
            estimates.finished(result)
        done += 1
        train_metrics = result["splits"]["train"]["metrics"]
        log(f"[{skipped + done}/{len(specs)}] {spec.run_id}: error on own states "
            f"{train_metrics['error_on_policy']:.3f}, collisions "
            f"{train_metrics['collision_rate']:.3f}, "
            f"{result['resources']['train_seconds'] + result['resources']['eval_seconds']:.0f} s")
        sys.stdout.flush()
    return {"runs": len(specs), "ran": done, "measured_again": again, "skipped": skipped,
            "failed": failed,
            "left": [RunSpec.from_dict(t["spec"]).run_id for t in left],
            "pace": estimates.pace if estimates.paces else None,
            "wall_seconds": time.perf_counter() - start,
            "runs_dir": str(out / "runs")}
