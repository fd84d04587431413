"""``roadmimic run``: a suite's grid of runs — demonstrations, training, evaluation — each run's
RunResult JSON written atomically, so an interrupted grid (even ``kill -9``) resumes where it
stopped with nothing lost or duplicated.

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

import concurrent.futures
import dataclasses
import importlib.metadata as importlib_metadata
import itertools
import json
import multiprocessing
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from roadmimic import agents, envs
from roadmimic.bench.grid import sandbox
from roadmimic.bench.runs import results, suites, training
from roadmimic.bench.runs.results import RESULT_SCHEMA
from roadmimic.bench.runs.suites import Suite
from roadmimic.bench.scoring import evaluation
from roadmimic.core import numerics, outputs
from roadmimic.core.userinput import InputError, Problem, Validator, read_json
from roadmimic.data import datasets

# beside the simulators datasets record: what training and scoring depend on
TRAINING_PACKAGES = ("torch", "stable-baselines3", "scikit-learn", "scipy", "safetensors")
REPO = Path(__file__).resolve().parents[2]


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


def plan(suite: Suite, out: Path, *, methods: Iterable[str] | None = None,
         seeds: int | None = None, agent_for: dict[str, str] | None = None,
         settings_for: dict[str, dict[str, Any]] | None = None,
         submission: str | None = None) -> list[RunSpec]:
    """The suite's runs, scenario-major. ``agent_for`` maps extra board names to entry points
    (submissions); ``settings_for`` overrides the suite's per-method settings. With tiers, a
    method that uses the env runs once per tier, any other once (``suites.uses_tiers``); a
    submitted agent, whose needs are not read here (its code runs only in the sandbox), runs at
    every tier."""
    agent_for = dict(agent_for or {})
    chosen = list(methods) if methods is not None else list(suite.methods)
    settings_for = {**suite.settings, **(settings_for or {})}
    specs = []
    for sc in suite.scenarios:
        transfers = sc.transfer_splits()
        eval_seeds = {s: suite.eval_seed_for(sc.name, s) for s in sc.splits}
        eval_seeds.update({key: suite.eval_seed_for(*target) for key, target in transfers.items()})
        for method in chosen:
            tiered = suite.tiers and (method in agent_for
                                      or suites.uses_tiers(agents.METHODS[method].needs))
            for tier, seed in itertools.product(suite.tiers if tiered else (None,),
                                                range(seeds if seeds is not None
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


def provenance(demos: Path | None = None) -> dict[str, Any]:
    """Git commit (and whether the tree had changes), package versions, the numeric platform,
    dataset checksums."""
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "HEAD") or "unknown"
    dirty = bool(git("status", "--porcelain", "--untracked-files=no")) if commit != "unknown" \
        else None
    packages = datasets.package_versions()
    for name in TRAINING_PACKAGES:
        try:
            packages[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            packages[name] = "not installed"
    out: dict[str, Any] = {"git_commit": commit, "git_dirty": dirty, "packages": packages,
                           "python": platform.python_version(), "numerics": numerics.platform()}
    if demos is not None:
        meta = datasets.read_metadata(demos)
        out["dataset_sha256"] = {name: f["sha256"] for name, f in meta["files"].items()}
        out["dataset_seeds"] = {"seed": meta["seed"], "episode_seeds": meta["episode_seeds"]}
    return out


def run_one(spec_data: dict[str, Any], kept: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train and evaluate one run; returns its RunResult (the driver writes it). A submitted
    agent's actions are checked at every step (``agents.testing.CheckedAgent``). With ``kept``,
    the run's earlier RunResult (``kept_training``), its policy is loaded and measured again,
    and the training's resources and commit are that RunResult's."""
    import torch

    from roadmimic.agents.api import Budget
    from roadmimic.agents.testing import CheckedAgent

    torch.set_num_threads(1)  # one core per run: the executor parallelises across runs
    spec = RunSpec.from_dict(spec_data)
    scenario = envs.load_scenario(spec.scenario)
    trained = None
    if kept is not None:
        try:
            trained = training.load_policy(Path(spec.policy_dir))
        except InputError:  # not the policy kept_training read: train it again
            kept = None
    if trained is None:
        trained = training.train(spec.agent, spec.scenario, demos=Path(spec.demos),
                                 out=Path(spec.policy_dir), seed=spec.seed,
                                 settings=spec.settings, budget=Budget(**spec.budget),
                                 force=True)
    agent = CheckedAgent(trained, trained.action_space) if agents.is_entry_point(spec.agent) \
        else trained
    splits = {}
    for split in spec.splits:
        target, target_split = spec.transfers.get(split, (scenario.name, split))
        splits[split] = evaluation.evaluate_policy(
            agent, scenario if target == scenario.name
            else suites.transfer_scenario(scenario, target),
            split=target_split, episodes=spec.eval_episodes, seed=spec.eval_seeds[split],
            horizons=spec.horizons)
        if split in spec.transfers:
            splits[split].update(scenario=target, scenario_hash=suites.transfer_scenario(
                scenario, target).hash)
    if kept is None:
        usage = dataclasses.asdict(trained.usage)
        usage["train_seconds"] = usage["wall_seconds"]
        made = provenance(Path(spec.demos))
    else:
        usage = {k: v for k, v in kept["resources"].items() if k != "eval_seconds"}
        made = {**provenance(Path(spec.demos)), "trained_by": {
            k: kept["provenance"].get(k) for k in ("git_commit", "git_dirty")}}
    return {
        "schema_version": RESULT_SCHEMA, "run_id": spec.run_id, "suite": spec.suite,
        "scenario": {"name": scenario.name, "hash": scenario.hash}, "method": spec.method,
        "agent": spec.agent, "config": dataclasses.asdict(trained.config),
        "method_version": type(trained).version, "evaluation_version": evaluation.VERSION,
        "seed": spec.seed,
        "budget": spec.budget, "submission": spec.submission,
        "resources": {**usage,
                      "eval_seconds": sum(s["wall_seconds"] for s in splits.values())},
        "splits": splits, "spec": dataclasses.asdict(spec), "provenance": made,
    }


def sandboxed(spec: RunSpec) -> bool:
    """Does this run go through the sandbox? A submission's runs and any entry point do."""
    return spec.submission is not None or agents.is_entry_point(spec.agent)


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


def make_demos(args: dict[str, Any]) -> str:
    """Generate one scenario's expert demonstrations (a task, so the executor runs them too),
    refused like ``roadmimic demos generate``'s when the expert fails too often."""
    out = Path(args["out"])
    datasets.generate(args["scenario"], split="train", episodes=args["episodes"],
                      seed=args["seed"], out=out, force=True,
                      max_failure=datasets.EXPERT_FAILURE_LIMIT)
    return str(out)


# ---- executors: map a function over plain-dict tasks, yielding (task, result, error) as each
# finishes; a failed task yields its exception so the other runs go on ----

Outcome = tuple[dict, Any, BaseException | None]

def local_executor(fn: Callable[[dict], Any], tasks: Iterable[dict], workers: int
                   ) -> Iterator[Outcome]:
    """Spawned processes: each has its own simulator (libsumo allows one per process), and
    dies with the driver. A task is taken from ``tasks`` when a worker is free for it (at most
    ``workers`` at once), so a lazy ``tasks`` chooses each next one then (``_feed``)."""
    ctx = multiprocessing.get_context("spawn")
    feed = iter(tasks)
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                initializer=outputs.die_with_parent,
                                                initargs=(os.getpid(),)) as pool:
        running: dict[concurrent.futures.Future, dict] = {}
        while True:
            while len(running) < workers and (task := next(feed, None)) is not None:
                running[pool.submit(fn, task)] = task
            if not running:
                return
            done, _ = concurrent.futures.wait(running,
                                              return_when=concurrent.futures.FIRST_COMPLETED)
            for fut in done:
                error = fut.exception()
                yield running.pop(fut), None if error else fut.result(), error


def ray_executor(fn: Callable[[dict], Any], tasks: Iterable[dict], workers: int,
                 address: str | None = None) -> Iterator[Outcome]:
    """A Ray task per item on ``ray.init(address)``; a local cluster of ``workers`` CPUs when no
    address is given. Each task asks for one CPU; at most as many are submitted at once as
    there are CPUs (``workers`` on a local cluster, all of a cluster's), each taken from
    ``tasks`` when one ends, as ``local_executor`` takes them."""
    import ray

    started = not ray.is_initialized()
    scratch = None
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # a local cluster keeps its session files in our scratch, not in /tmp/ray; a short
            # path, as Ray's sockets live there
            scratch = outputs.scratch_dir("r", short=True)
            # the working directory too: a submission's module:Class may live there
            path = os.pathsep.join([str(REPO), os.getcwd()])
            env = {"PYTHONPATH": path}
            if outputs.SCRATCH_ENV in os.environ:
                env[outputs.SCRATCH_ENV] = os.environ[outputs.SCRATCH_ENV]
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": env}, _temp_dir=str(scratch.resolve()))
    try:
        remote = ray.remote(num_cpus=1)(fn)
        slots = workers if scratch is not None else max(
            workers, int(ray.cluster_resources().get("CPU", 1)))
        feed = iter(tasks)
        pending: dict[Any, dict] = {}
        while True:
            while len(pending) < slots and (task := next(feed, None)) is not None:
                pending[remote.remote(task)] = task
            if not pending:
                break
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    yield task, ray.get(ref), None
                except ray.exceptions.RayTaskError as err:
                    yield task, None, err
    finally:
        if started:
            ray.shutdown()
        if scratch is not None:
            outputs.release_scratch(scratch)


def executor_for(name: str, workers: int, address: str | None = None
                 ) -> Callable[[Callable, Iterable[dict]], Iterator[Outcome]]:
    if name == "local":
        return lambda fn, tasks: local_executor(fn, tasks, workers)
    if name == "ray":
        return lambda fn, tasks: ray_executor(fn, tasks, workers, address)
    raise InputError(Problem(f"unknown executor {name!r} (local, ray)", "executor"))


# ---- the grid ----

def result_path(out: Path, spec: RunSpec) -> Path:
    return outputs.inside(out, "runs", f"{spec.run_id}.json")


# where a run kept its files: a result moved to another output directory (runs of a suite run
# in parts, gathered from several) is the same run
LOCATION_FIELDS = ("demos", "policy_dir")


def finished(path: Path, spec: RunSpec, scenario: envs.Scenario,
             transfers: dict[str, envs.Scenario] | None = None) -> bool:
    """A complete result for this run (atomic writes mean a file is whole or absent), trained
    as this run trains (``_trained_as``) and measured by this evaluation."""
    data = _result(path)
    return (data is not None and _trained_as(data, spec, scenario, transfers or {})
            and data.get("evaluation_version", 1) == evaluation.VERSION)


def kept_training(path: Path, spec: RunSpec, scenario: envs.Scenario,
                  transfers: dict[str, envs.Scenario] | None = None) -> dict[str, Any] | None:
    """The RunResult at ``path`` when only an older evaluation measured it and the policy its
    training wrote is still in the run's policy directory: the run is then measured again from
    that policy (``run_one``'s ``kept``) instead of trained again, since the same training
    makes the same policy. The policy's ``config.json`` must name the RunResult's method, seed
    and configuration, and be no newer than the RunResult (a later training of the run, cut off
    before it wrote its RunResult, is not that run's). A submitted agent's runs are never kept
    (its code runs only in the sandbox)."""
    data = _result(path)
    if (data is None or sandboxed(spec) or data.get("evaluation_version", 1) == evaluation.VERSION
            or not _trained_as(data, spec, scenario, transfers or {})):
        return None
    config_file = Path(spec.policy_dir) / agents.CONFIG_FILE
    try:
        saved = read_json(config_file)
        newest = max(f.stat().st_mtime for f in Path(spec.policy_dir).iterdir())
        if newest > path.stat().st_mtime:
            return None
    except (InputError, OSError, ValueError):  # no policy there, or not one that reads
        return None
    same = (isinstance(saved, dict) and saved.get("method") == spec.agent
            and saved.get("seed") == spec.seed and saved.get("config") == data.get("config"))
    return data if same else None


def _result(path: Path) -> dict[str, Any] | None:
    try:
        return results.load_run(path)
    except InputError:
        return None


def _trained_as(data: dict[str, Any], spec: RunSpec, scenario: envs.Scenario,
                transfers: dict[str, envs.Scenario]) -> bool:
    """Was ``data`` made by this run's training? Not if from another spec (other settings, seeds
    or budget, not ``LOCATION_FIELDS``), of another version of the scenario or of a transfer
    split's scenario (``transfers``: split -> the scenario it drives), of another version or
    other defaults of a built-in method, or made on another numeric platform
    (``core.numerics``: its kernels round otherwise)."""
    def what(spec_data: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in spec_data.items() if k not in LOCATION_FIELDS}

    return (what(data["spec"]) == what(json.loads(json.dumps(dataclasses.asdict(spec))))
            and data["scenario"]["hash"] == scenario.hash
            and all(data["splits"].get(split, {}).get("scenario_hash") == sc.hash
                    for split, sc in transfers.items())
            and data["provenance"].get("numerics") == numerics.platform()
            and _same_method(data, spec))


def _same_method(data: dict[str, Any], spec: RunSpec) -> bool:
    """Is a built-in method today what made ``data``: the same ``Agent.version``, and its config
    equal on every key both have? A key added since, at a default that keeps what came before,
    is no difference (a default that does not comes with a new version). A submitted agent is
    not read here (its code runs only in the sandbox)."""
    if spec.agent not in agents.METHODS:
        return True
    method = agents.METHODS[spec.agent]
    try:
        today = json.loads(json.dumps(dataclasses.asdict(
            training.method_settings(method, dict(spec.settings)))))
    except InputError:  # a setting the method no longer has: the run cannot be this one
        return False
    recorded = data.get("config") or {}
    return (data.get("method_version", 1) == method.version
            and all(recorded[k] == v for k, v in today.items() if k in recorded))


def _current_demos(path: Path, scenario_hash: str, suite: Suite) -> bool:
    """A whole dataset at ``path`` made from this version of its scenario, with the suite's
    demonstration episodes and seed."""
    try:
        meta = datasets.check(path)
    except datasets.DatasetError:
        return False
    return (meta["scenario"]["hash"] == scenario_hash and meta["seed"] == suite.demo_seed
            and meta["counts"]["episodes"] == suite.demo_episodes)


def run_grid(suite: Suite, specs: list[RunSpec], out: Path, *, executor: str = "local",
             workers: int = 1, address: str | None = None,
             limits: sandbox.Limits = sandbox.DEFAULT_LIMITS, within: float | None = None,
             log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run every spec not yet finished, holding ``out``'s lock; returns counts and wall time,
    the one-line reason of each failed run, and the runs ``left`` unstarted: with ``within``
    (seconds), a run starts only if it is expected to end within that long of the grid's start
    (``_feed``), so a grid run in parts stops with no run cut off."""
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
        if not _current_demos(path, scenarios[name].hash, suite):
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
    estimates = _Estimates.of(out / "runs") if within is not None else _Estimates()
    left: list[dict] = []
    feed = _feed(tasks, estimates, None if within is None else start + within, left)
    for task, result, error in run(run_task, feed):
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


# ---- a grid in parts: which run still fits the time given ----

def _duration_keys(scenario: str, method: str, tier: str | None) -> tuple[tuple, ...]:
    """What a run's expected time is read from, in turn: runs of its scenario, method and tier;
    of its scenario and tier, any method (at one budget the simulator's steps dominate, and
    scenarios differ most); of its method and tier on any scenario."""
    return ("run", scenario, method, tier), ("scenario", scenario, tier), ("method", method, tier)


class _Estimates:
    """How long a run is expected to take (training + evaluation), from the finished runs like
    it (``_duration_keys``): the longest of them, for a margin. The runs on record were timed
    on whichever machine made them; this grid's own runs tell this machine's pace against them
    (the median over its runs of their time ÷ the median time on record of the same scenario,
    method and tier), which scales the record's times. The grid's own times count unscaled."""

    def __init__(self) -> None:
        self.on_record: dict[tuple, list[float]] = {}
        self.own: dict[tuple, list[float]] = {}
        self.paces: list[float] = []

    @staticmethod
    def _timed(result: dict[str, Any]) -> tuple[tuple[tuple, ...], float]:
        used, spec = result["resources"], result["spec"]
        return (_duration_keys(spec["scenario"], spec["method"], spec.get("tier")),
                used.get("train_seconds", 0.0) + used.get("eval_seconds", 0.0))

    def record(self, result: dict[str, Any]) -> None:
        """A run finished before this grid (its time as its own machine measured it)."""
        keys, seconds = self._timed(result)
        for key in keys:
            self.on_record.setdefault(key, []).append(seconds)

    def finished(self, result: dict[str, Any]) -> None:
        """A run this grid made: its time, and this machine's pace against the record."""
        keys, seconds = self._timed(result)
        like = self.on_record.get(keys[0])
        if like and statistics.median(like) > 0:
            self.paces.append(seconds / statistics.median(like))
        for key in keys:
            self.own.setdefault(key, []).append(seconds)

    @property
    def pace(self) -> float:
        return statistics.median(self.paces) if self.paces else 1.0

    def seconds(self, task: dict) -> float:
        """The first of the task's keys that a finished run has (0 when none has: with nothing
        like it finished, a run is started); a run measured again from its kept policy, its
        earlier evaluation's time."""
        if "kept" in task:
            return task["kept"]["resources"].get("eval_seconds", 0.0) * self.pace
        spec = task["spec"]
        for key in _duration_keys(spec["scenario"], spec["method"], spec.get("tier")):
            if key in self.own or key in self.on_record:
                return max(max(self.own.get(key, [0.0])),
                           max(self.on_record.get(key, [0.0])) * self.pace)
        return 0.0

    @classmethod
    def of(cls, runs: Path) -> _Estimates:
        """From the finished runs in ``runs``."""
        estimates = cls()
        for path in sorted(runs.glob("*.json")):
            try:
                estimates.record(results.load_run(path))
            except InputError:
                continue  # not a run: nothing to learn from it (``finished`` makes it again)
        return estimates


def _feed(tasks: list[dict], estimates: _Estimates, deadline: float | None,
          left: list[dict]) -> Iterator[dict]:
    """``tasks`` in order, each chosen when a worker is free for it: before ``deadline``
    (``time.perf_counter``), the first expected to end by then (``_Estimates``, which the
    grid's own runs add to), the others put in ``left`` once none fits."""
    pending = list(tasks)
    while pending:
        pick = pending[0]
        if deadline is not None:
            remaining = deadline - time.perf_counter()
            pick = next((t for t in pending if estimates.seconds(t) <= remaining), None)
            if pick is None:
                break
        pending.remove(pick)
        yield pick
    left.extend(pending)
