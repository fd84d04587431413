"""The roadmimic command line.

Exit codes: 0 success; 2 bad input (a file, a directory, an argument, an output that must not be
replaced), one line per problem on stderr naming the option, or the file and field, and no
traceback; 1 a check that did not pass (``run`` with failed runs, ``verify``, ``perf identity``)
or a bug (with its traceback).

Library code raises ``core.userinput.InputError`` naming fields and parameters (``out``,
``settings.hidden``); this module alone words them as options (``OPTIONS``: ``--out``, ``--set
hidden``). Every command returns an ``Output`` and ``emit`` prints it, as JSON with ``--json`` or
as text; progress lines go through ``_progress`` (to stderr with ``--json``). Options shared by
several commands are added by the ``_*_option`` helpers, so they read and check the same
everywhere.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from roadmimic import envs
from roadmimic.core.outputs import OutputError
from roadmimic.core.userinput import InputError, Problem, to_json
from roadmimic.data import datasets
from roadmimic.data.drivers import DRIVERS
from roadmimic.envs.scenario import OBSERVATION_OPTIONS, SCHEMA, ScenarioError

# library parameter -> the option (or argument) that gives it on the command line
OPTIONS = {
    "out": "--out", "force": "--force", "demos": "--demos", "settings": "--set",
    "budget": "--budget", "split": "--split", "episodes": "--episodes", "seed": "--seed",
    "workers": "--workers", "executor": "--executor", "runs": "--runs", "reps": "--reps",
    "methods": "--methods", "seeds": "--seeds", "agent": "--agent", "board": "--board",
    "policy_dir": "POLICY_DIR", "method": "METHOD",
    "entry_point": "METHOD",
}
MAX_EPISODES = 10_000
MAX_WORKERS = 256


class UsageError(InputError):
    """Bad command-line input; the message is the one line shown."""


@dataclasses.dataclass
class Output:
    """What a command produced: ``data`` for ``--json``, ``text`` lines otherwise, the exit
    code."""

    data: Any
    text: list[str]
    code: int = 0


def _write(text: str, stream: Any) -> None:
    """Print and flush, a full disk or a closed pipe becoming one line (``OutputError``)."""
    try:
        print(text, file=stream, flush=True)
    except BrokenPipeError:
        raise
    except OSError as exc:
        raise OutputError(Problem(exc.strerror or str(exc), where=getattr(stream, "name",
                                                                          "output"))) from None


def emit(out: Output, as_json: bool) -> None:
    """The one place a command's result is printed."""
    if as_json:
        _write(to_json(out.data, sort_keys=True).rstrip("\n"), sys.stdout)
    elif out.text:
        _write("\n".join(out.text), sys.stdout)


def _progress(args: argparse.Namespace) -> Callable[[str], None]:
    """Where progress lines go: stdout, or stderr when stdout carries JSON."""
    stream = sys.stderr if getattr(args, "json", False) else sys.stdout
    return lambda line: _write(line, stream)


def _message(problem: Problem) -> str:
    """A library problem as the command line words it: a parameter as its option."""
    head, _, rest = problem.field.partition(".")
    if not problem.where and head in OPTIONS:
        problem = Problem(problem.what, rest, OPTIONS[head], problem.mentions)
    return problem.render(lambda name: OPTIONS.get(name, name))


@contextlib.contextmanager
def _given_as(field: str) -> Iterator[None]:
    """Problems raised in the block are about the values of parameter ``field``."""
    try:
        yield
    except InputError as err:
        raise type(err).of(err, field) from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        # main prints "roadmimic: error: ": a subcommand's parser names only the subcommand
        command = self.prog.removeprefix("roadmimic").strip()
        raise UsageError(f"{command}: {message}" if command else message)


def _whole(name: str, lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}"
                                             ) from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be in [{lo}, {hi}], got {value}")
        return value
    return parse


def _number(name: str, lo: float, hi: float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not lo < value <= hi:  # also refuses nan
            raise argparse.ArgumentTypeError(f"{name} must be in ({lo:g}, {hi:g}], got {text}")
        return value
    return parse


def _whole_list(name: str, lo: int, hi: int) -> Callable[[str], list[int]]:
    def parse(text: str) -> list[int]:
        one = _whole(name, lo, hi)
        try:
            return [one(part) for part in text.split(",")]
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"{name} must be whole numbers in [{lo}, {hi}] "
                                             f"separated by commas, got {text!r}") from None
    return parse


_workers_list = _whole_list("--workers", 1, MAX_WORKERS)


# --- options shared by several commands ---------------------------------------------------------


def _json_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="machine-readable output")


def _scenario_option(p: argparse.ArgumentParser, split: bool = True) -> None:
    p.add_argument("name", metavar="NAME", help="scenario name or file")
    if split:
        p.add_argument("--split", default="train")


def _seed_option(p: argparse.ArgumentParser, *, required: bool = False, default: int = 0,
                 help: str | None = None) -> None:
    p.add_argument("--seed", type=_whole("--seed", 0, 2**31 - 1), required=required,
                   default=None if required else default, help=help)


def _option_backends() -> dict[str, tuple[str, ...] | None]:
    """Each opt-in observation block and the backends that have it (``None``: both)."""
    observation = SCHEMA["observation"].schema
    return {o: observation[o].only for o in OBSERVATION_OPTIONS}


def _episodes_option(p: argparse.ArgumentParser, *, required: bool = False,
                     default: int | None = None, name: str = "--episodes") -> None:
    p.add_argument(name, type=_whole(name, 1, MAX_EPISODES), required=required, default=default)


def _out_option(p: argparse.ArgumentParser, *, metavar: str, required: bool = True,
                help: str | None = None) -> None:
    p.add_argument("--out", required=required, default=None, metavar=metavar, help=help)


def _force_option(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--force", action="store_true",
                   help=f"replace an existing {what} (never anything else)")


def _suite_option(p: argparse.ArgumentParser, default: str | None = None) -> None:
    p.add_argument("--suite", required=default is None, default=default,
                   help="smoke, quick, standard or a suite file")


def _methods_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", default=None, metavar="A,B", help="a subset of the suite's")
    p.add_argument("--seeds", type=_whole("--seeds", 1, 100), default=None,
                   help="seeds per (scenario, method) (default: the suite's)")


def _executor_options(p: argparse.ArgumentParser, workers: bool = True) -> None:
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    if workers:
        p.add_argument("--workers", type=_whole("--workers", 1, MAX_WORKERS), default=1,
                       help="runs at once (local processes, or CPUs of a local Ray cluster)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address for ray.init (default: start a local cluster)")


def _limits_options(p: argparse.ArgumentParser) -> None:
    from roadmimic.bench.grid.sandbox import DEFAULT_LIMITS

    p.add_argument("--time-limit", type=_number("--time-limit", 0, 7 * 24 * 3600),
                   default=DEFAULT_LIMITS.seconds, metavar="SECONDS",
                   help=f"wall clock per sandboxed job (default {DEFAULT_LIMITS.seconds:g})")
    p.add_argument("--memory-limit", type=_number("--memory-limit", 0.25, 16_384),
                   default=DEFAULT_LIMITS.memory / 2**30, metavar="GIB",
                   help=f"memory per sandboxed job (default "
                        f"{DEFAULT_LIMITS.memory / 2**30:g} GiB)")


def _limits(args: argparse.Namespace) -> Any:
    from roadmimic.bench.grid.sandbox import Limits

    return Limits(seconds=args.time_limit, memory=int(args.memory_limit * 2**30))


def _split(scenario: envs.Scenario, split: str) -> str:
    if split not in scenario.splits:
        raise UsageError(Problem(f"scenario {scenario.name} has no split {split!r} "
                                 f"(have {', '.join(scenario.splits)})", where="--split"))
    return split


def _subset(text: str, names: list[str], what: str, suite: Any, option: str) -> list[str]:
    """``text`` (``A,B``) as names of the suite's ``what``s, or a usage error naming one."""
    chosen = [m.strip() for m in text.split(",") if m.strip()]
    unknown = [m for m in chosen if m not in names]
    if not chosen or unknown:
        raise UsageError(Problem(f"{unknown[0] if unknown else text!r} is not a {what} of "
                                 f"suite {suite.name} (has: {', '.join(names) or 'none'})",
                                 where=option))
    return chosen


def _suite_methods(text: str | None, suite: Any) -> list[str] | None:
    return None if text is None else _subset(text, list(suite.methods), "method", suite,
                                             "--methods")


# --- scenarios ---------------------------------------------------------------------------------


def cmd_scenarios_list(args: argparse.Namespace) -> Output:
    rows = [{"name": s.name, "backend": s.backend, "splits": list(s.splits),
             "action": s.action_mode, "max_agents": s.max_agents, "file": str(s.file),
             "hash": s.hash, "description": s.description} for s in envs.iter_scenarios()]
    text = [f"{'name':<14}{'backend':<9}{'action':<13}{'agents':>6}  splits"]
    text += [f"{r['name']:<14}{r['backend']:<9}{r['action']:<13}{r['max_agents']:>6}  "
             f"{', '.join(r['splits'])}" for r in rows]
    return Output(rows, text)


def cmd_scenarios_validate(args: argparse.Namespace) -> Output:
    problems: list[Problem] = []
    rows = []
    for file in args.files:
        try:
            scenario = envs.load_scenario(Path(file))
        except ScenarioError as exc:
            problems.extend(exc.entries)
        else:
            rows.append({"file": file, "name": scenario.name, "backend": scenario.backend,
                         "splits": list(scenario.splits), "hash": scenario.hash})
            if scenario.name != Path(file).stem:
                rows[-1]["note"] = (f"its name is {scenario.name!r}, not the file's "
                                    f"{Path(file).stem!r}: datasets, runs and boards call it "
                                    f"{scenario.name!r}")
            if not args.json:
                note = f"; note: {rows[-1]['note']}" if "note" in rows[-1] else ""
                _write(f"{file}: ok ({scenario.name}, {scenario.backend}, splits "
                       f"{', '.join(scenario.splits)}, hash {scenario.hash}){note}", sys.stdout)
    if problems:
        raise ScenarioError(problems)
    return Output(rows, [])


def cmd_scenarios_show(args: argparse.Namespace) -> Output:
    import yaml

    scenario = envs.load_scenario(args.name)
    cfg = envs.scenario.applicable(scenario.config(_split(scenario, args.split)))
    cfg["hash"] = scenario.hash
    return Output(cfg, [yaml.safe_dump(cfg, sort_keys=False).rstrip("\n")])


def cmd_scenarios_preview(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.preview import PreviewError, preview
    from roadmimic.bench.runs import training

    scenario = envs.load_scenario(args.name)
    if Path(args.out).suffix.lower() != ".gif":
        raise UsageError(Problem(f"expected a .gif file name, got {args.out}", where="--out"))
    split = _split(scenario, args.split)
    policy = None
    if args.policy is not None:
        policy = training.load_policy(Path(args.policy), _agent_option(args.agent))
    elif args.agent is not None:
        raise UsageError(Problem("is the code of a --policy; give the policy too",
                                 where="--agent"))
    try:
        frames = preview(args.name, Path(args.out), split=split, steps=args.steps,
                         seed=args.seed, policy=policy)
    except PreviewError as err:
        raise UsageError(Problem(str(err), where=f"--policy {args.policy}")) from None
    who = "the expert" if policy is None else f"{policy.name} from {args.policy}"
    return Output({"out": args.out, "frames": frames, "driver": who},
                  [f"wrote {args.out} ({frames} frames, {who} driving)"])


def cmd_scenarios_learnability(args: argparse.Namespace) -> Output:
    """Ceilings of BC and k-nearest neighbours on held-out expert states (bench/learnability)."""
    import torch

    from roadmimic.bench.harness import learnability

    torch.set_num_threads(1)  # small networks: more threads only oversubscribe the cores
    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)
    options = [o.strip() for o in args.options.split(",") if o.strip()] if args.options else []
    if options:  # a bad name is refused by the scenario schema, naming the field
        with _given_as("--options"):
            envs.load_scenario(args.name, observation={o: True for o in options})
    report = learnability.learnability(args.name, episodes=args.episodes,
                                       held_out=args.held_out, seed=args.seed, split=split,
                                       options=options, progress=_progress(args))
    return Output(report, learnability.render(report).rstrip("\n").split("\n"))


# --- demonstrations ----------------------------------------------------------------------------


def cmd_demos_generate(args: argparse.Namespace) -> Output:
    from tqdm import tqdm

    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)

    def progress(it):
        return tqdm(it, desc=f"{scenario.name}/{split}", unit="episode", file=sys.stderr,
                    disable=None, total=args.episodes)

    result = datasets.generate(args.name, split=split, episodes=args.episodes, seed=args.seed,
                               out=Path(args.out), policy=args.policy, force=args.force,
                               progress=progress, workers=args.workers,
                               max_failure=datasets.EXPERT_FAILURE_LIMIT,
                               **_engine(scenario, args.engine))
    return Output({"path": str(result.path), **result.metadata},
                  [_summary_line(result.path, result.metadata)])


def _summary_line(path: Path, meta: dict[str, Any]) -> str:
    c, s = meta["counts"], meta.get("summary", {})
    return (f"{path}: {meta['scenario']['name']}/{meta['split']} {meta['policy']}: "
            f"{c['episodes']} episodes, {c['transitions']} transitions, {c['agents']} agents, "
            f"collision rate {s.get('collision_rate', float('nan')):.3f}, "
            f"off-road rate {s.get('off_road_rate', float('nan')):.3f}, "
            f"mean speed {s.get('mean_speed', float('nan')):.2f} m/s")


def cmd_demos_check(args: argparse.Namespace) -> Output:
    problems: list[Problem] = []
    results, text = [], []
    for directory in args.dirs:
        try:
            meta = datasets.check(Path(directory))
            entry = {"path": directory, "ok": True, "counts": meta["counts"],
                     "summary": meta.get("summary", {})}
            if args.relabel:
                entry["relabel"] = datasets.relabel(Path(directory), episodes=args.relabel)
        except datasets.DatasetError as exc:
            problems.extend(exc.entries)
            continue
        results.append(entry)
        text.append(_summary_line(Path(directory), meta))
        if args.relabel:
            r = entry["relabel"]
            text.append(f"  relabel: {r['exact']:.4f} exact over {r['states']} states, "
                        f"max |diff| {r['max_abs_diff']:.2e}")
    if problems:
        emit(Output(results, text), args.json)  # the good ones, then one line per problem
        raise datasets.DatasetError(problems)
    return Output(results, text)


def cmd_demos_export(args: argparse.Namespace) -> Output:
    from roadmimic.data import export

    done = export.export(Path(args.dir), Path(args.out), format=args.format, force=args.force)
    if args.format == "highd":
        return Output({"out": args.out, **done},
                      [f"{args.out}: {done['recordings']} highD recordings (NN_tracks.csv, "
                       f"NN_recordingMeta.csv), {done['vehicles']} vehicles; `roadmimic demos "
                       "import` reads them"])
    read = (f"MINARI_DATASETS_PATH={args.out} and minari.load_dataset({done['dataset_id']!r})"
            if args.format == "minari" else
            f"imitation.data.serialize.load_with_rewards({args.out!r})")
    return Output({"out": args.out, **done},
                  [f"{args.out}: {done['dataset_id']} as {args.format}, {done['episodes']} "
                   f"trajectories (one per agent trajectory), {done['steps']} steps; read it with "
                   f"{read}"])


def cmd_demos_import(args: argparse.Namespace) -> Output:
    from roadmimic.data import tracks

    done = tracks.read([Path(f) for f in args.tracks], args.scenario, split=args.split,
                       out=Path(args.out), force=args.force)
    return Output({"out": args.out, **done},
                  [f"{args.out}: {args.scenario}/{args.split} from {done['episodes']} recordings, "
                   f"{done['transitions']} transitions of {done['agents']} vehicles (actions "
                   "inferred from the kinematics); "
                   f"{done['upper_carriageway_left_out']} vehicles driving in -x left out"])


# --- performance -------------------------------------------------------------------------------


def _engine(scenario: envs.Scenario, engine: str | None) -> dict[str, str]:
    """``--engine`` as a scenario override; refused on scenarios that have one engine only."""
    if engine is None:
        return {}
    _highway_only(scenario, "--engine")
    return {"engine": engine}


def _highway_only(scenario: envs.Scenario, option: str) -> None:
    if scenario.backend != "highway":
        raise UsageError(Problem(f"scenario {scenario.name} runs on {scenario.backend}; only "
                                 "highway-env scenarios have a fast and a stock engine",
                                 where=option))


def cmd_perf_env(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.perf import measure_env

    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)
    if args.compare_stock:
        _highway_only(scenario, "--compare-stock")
    result = measure_env(args.name, split=split, steps=args.steps, seed=args.seed,
                         compare_stock=args.compare_stock, repeats=args.repeats,
                         **_engine(scenario, args.engine))
    runs = result["runs"]
    rows = [("", result)] if len(runs) == 1 else [(f" median of {len(runs)}", result)] + [
        (f" run {i}", run) for i, run in enumerate(runs, 1)]
    text = []
    for label, r in rows:
        line = (f"{result['scenario']}{label}: wrapper {r['wrapper_agent_steps_per_s']:.0f} "
                f"agent-steps/s, raw {r['raw_agent_steps_per_s']:.0f}, ratio raw/wrapper "
                f"{r['ratio']:.2f}")
        if "raw_stock_agent_steps_per_s" in r:
            line += (f"; stock raw {r['raw_stock_agent_steps_per_s']:.0f}, ratio "
                     f"{r['ratio_stock_raw']:.2f}")
        if args.compare_stock:
            line += (f"; fast {r['fast_agent_steps_per_s']:.0f}, stock "
                     f"{r['stock_agent_steps_per_s']:.0f}, speed-up {r['speedup']:.1f}x")
        text.append(line)
    text.append(f"{result['scenario']}: first env, reset and step {result['warmup_s']:.1f} s "
                f"(not timed above)")
    return Output(result, text)


def cmd_perf_identity(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.perf import HIGHWAY_POLICIES, identity

    names = args.names or [s.name for s in envs.iter_scenarios() if s.backend == "highway"]
    policies = args.policy.split(",")
    bad = [p for p in policies if p not in HIGHWAY_POLICIES]
    if bad:
        raise UsageError(Problem(f"{bad[0]!r} is not one of {', '.join(HIGHWAY_POLICIES)}",
                                 where="--policy"))
    scenarios = [envs.load_scenario(name) for name in names]
    for scenario in scenarios:
        _highway_only(scenario, "perf identity")
        _split(scenario, args.split)
    progress = _progress(args)
    results = []
    for scenario in scenarios:
        for policy in policies:
            result = identity(str(scenario.file), policy=policy, seeds=args.seeds,
                              steps=args.steps, split=args.split, first_seed=args.seed)
            result["scenario"] = scenario.name
            results.append(result)
            m = result["mismatch"]
            verdict = "identical" if m is None else (
                f"DIFFERENT at seed {m['seed']} step {m['step']}: {m['field']} [{m['key']}]")
            progress(f"{scenario.name}/{policy}: {result['seeds']} seeds, "
                     f"{result['policy_steps']} policy steps, {result['episodes']} episodes, "
                     f"{result['agent_steps']} agent-steps: {verdict}")
            if result["mismatch"] is not None:
                break
        if results[-1]["mismatch"] is not None:
            break
    return Output(results, [], 0 if all(r["mismatch"] is None for r in results) else 1)


def cmd_perf_sample(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.perf import measure_sampling

    scenario = envs.load_scenario(args.name)
    results = measure_sampling(args.name, split=_split(scenario, args.split),
                               episodes=args.episodes, seed=args.seed, workers=args.workers,
                               **_engine(scenario, args.engine))
    return Output(results, [f"{r['scenario']}: {r['workers']} worker(s): "
                            f"{r['agent_steps_per_s']:.0f} agent-steps/s ({r['transitions']} "
                            f"transitions, {r['episodes']} episodes, {r['seconds']:.1f} s)"
                            for r in results])


def cmd_perf_grid(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.perf import measure_grid
    from roadmimic.bench.runs.suites import load_suite

    suite = load_suite(args.suite)
    results = measure_grid(args.suite, executor=args.executor, workers=args.workers,
                           methods=_suite_methods(args.methods, suite), seeds=args.seeds)
    return Output(results, [f"{r['suite']} ({r['runs']} runs), {r['executor']} executor, "
                            f"{r['workers']} worker(s): {r['seconds']:.1f} s, "
                            f"{r['runs_per_minute']:.1f} runs/min, speedup {r['speedup']:.2f}"
                            for r in results])


def cmd_perf_train(args: argparse.Namespace) -> Output:
    from roadmimic import agents
    from roadmimic.bench.harness.perf import measure_train, parallel_settings
    from roadmimic.bench.runs import training

    sampling = [m for m, cls in agents.METHODS.items() if hasattr(cls, "sampling_only")]
    if args.method not in sampling:
        raise UsageError(Problem(f"perf train measures the methods that sample the env: "
                                 f"{', '.join(sampling)} (got {args.method!r})", where="METHOD"))
    takes = parallel_settings(agents.METHODS[args.method])
    for flag, given, default in (("workers", args.workers, [1]),
                                 ("envs_per_worker", args.envs_per_worker, 1)):
        if given != default and flag not in takes:
            raise UsageError(Problem(f"{args.method} runs one env per worker: it takes no "
                                     f"--{flag.replace('_', '-')}",
                                     where=f"--{flag.replace('_', '-')}"))
    scenario = envs.load_scenario(args.name)
    with _given_as("settings"):
        settings = training.parse_assignments(args.set)
        training.method_settings(args.method, dict(settings))
    results = measure_train(args.method, args.name, workers=args.workers,
                            envs_per_worker=args.envs_per_worker, steps=args.steps,
                            seed=args.seed, demo_episodes=args.demo_episodes, settings=settings)
    text = []
    for r in results:
        shares = ", ".join(f"{k} {v:.0%}" for k, v in r["timing_share"].items() if v >= 0.005)
        text.append(f"{r['method']} on {scenario.name}, {r['workers']} worker(s) x "
                    f"{r['envs_per_worker']} env(s): env {r['env_agent_steps_per_s']:.0f} "
                    f"agent-steps/s, train {r['train_agent_steps_per_s']:.0f} agent-steps/s, "
                    f"efficiency {r['efficiency']:.2f}, speed-up {r['speedup']:.2f} ({shares})")
    return Output(results, text)


PEER_METHODS = ("bc", "dagger", "gail")


def cmd_perf_peer(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.perf import PEER_SCRIPT, measure_peer

    methods = tuple(m.strip() for m in args.methods.split(","))
    bad = [m for m in methods if m not in PEER_METHODS]
    if bad:
        raise UsageError(Problem(f"{bad[0]!r} is not one of {', '.join(PEER_METHODS)}",
                                 where="--methods"))
    if not Path(args.python).is_file():
        raise UsageError(Problem("no such interpreter (scripts/peer-imitation makes one)",
                                 where=f"--python {args.python}"))
    script = Path(args.script) if args.script else PEER_SCRIPT
    if not script.is_file():
        raise UsageError(Problem("no such file (the peer script is the repository's "
                                 "scripts/tools/peer_imitation.py)", where=f"--script {script}"))
    results = measure_peer(args.python, seed=args.seed, methods=methods, script=script,
                           dagger_steps=args.dagger_steps, gail_max_steps=args.gail_max_steps)
    text = []
    for method in methods:
        r = results[method]
        key = "seconds_to_500" if method == "gail" else "seconds"

        def show(side: dict[str, Any], key: str = key) -> str:
            seconds = "not reached" if side[key] is None else f"{side[key]:.1f} s"
            return f"{seconds}, {side['env_steps']} env steps, return {side['return']:.0f}"

        ratio = "n/a" if r["time_ratio"] is None else f"{r['time_ratio']:.2f}"
        text.append(f"{method}: roadmimic {show(r['roadmimic'])}; imitation "
                    f"{show(r['imitation'])}; time ratio {ratio}")
    return Output(results, text)


# --- methods, training, evaluation --------------------------------------------------------------


def cmd_methods_list(args: argparse.Namespace) -> Output:
    from roadmimic import agents

    rows = [{"name": name, "needs": sorted(cls.needs), "action_modes": list(cls.action_modes),
             "summary": cls.summary} for name, cls in agents.METHODS.items()]
    text = [f"{'method':18} {'needs':45} {'action modes':24} summary"]
    text += [f"{r['name']:18} {', '.join(r['needs']) or 'nothing':45} "
             f"{', '.join(r['action_modes']):24} {r['summary']}" for r in rows]
    return Output(rows, text)


def cmd_methods_show(args: argparse.Namespace) -> Output:
    """Every ``--set`` key of a method (a built-in one, or yours as module:Class)."""
    from roadmimic.agents.settings import describe

    cls = _method(args.method)
    settings = describe(cls.Config)
    data = {"name": cls.name, "needs": sorted(cls.needs), "action_modes": list(cls.action_modes),
            "summary": cls.summary, "settings": settings}
    text = [f"{cls.name}: {cls.summary}",
            f"needs {', '.join(data['needs']) or 'nothing'}; action modes "
            f"{', '.join(data['action_modes'])}", "",
            f"{'--set KEY':22} {'type':8} {'default':14} meaning"]
    text += [f"{s['name']:22} {s['type']:8} {json.dumps(s['default']):14} {s['meaning']}"
             for s in settings]
    return Output(data, text)


def _method(spec: str) -> Any:
    """The ``Agent`` class of METHOD: a built-in method, or the user's own named on this command
    line as an entry point ``module:Class`` (imported from the working directory; its code runs
    here, as the user asked)."""
    from roadmimic import agents

    if spec not in agents.METHODS and not agents.is_entry_point(spec):
        raise UsageError(Problem(f"unknown method {spec!r} (known: {', '.join(agents.METHODS)}; "
                                 "or your own agent as module:Class, see docs/writing-an-agent.md)",
                                 where="METHOD"))
    with _given_as("method"):
        return agents.resolve_method(spec)


def cmd_train(args: argparse.Namespace) -> Output:
    from tqdm import tqdm

    from roadmimic.bench.runs import training

    method = _method(args.method)
    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)
    with _given_as("settings"):
        settings = training.parse_assignments(args.set)
        training.method_settings(method, dict(settings))
    with _given_as("budget"):
        budget = training.make_budget(training.parse_assignments(args.budget))
    bar = tqdm(desc=f"{method.name} on {scenario.name}", unit="epoch", file=sys.stderr,
               disable=None)

    def progress(row: dict[str, float]) -> None:
        bar.update(1)
        bar.set_postfix({k: f"{v:.3g}" for k, v in row.items() if k not in ("epoch", "round")})

    try:
        agent = training.train(method, args.name, demos=Path(args.demos), out=Path(args.out),
                               seed=args.seed, split=split, settings=settings, budget=budget,
                               force=args.force, progress=progress)
    finally:
        bar.close()
    u = agent.usage
    return Output({"out": args.out, "method": agent.name, "usage": dataclasses.asdict(u),
                   "curve": agent.curve},
                  [f"{args.out}: {agent.name} on {scenario.name}/{split}: "
                   f"{_curve_length(agent.curve)}, {u.demo_transitions} demo transitions, "
                   f"{u.env_steps} env "
                   f"agent-steps, {u.expert_queries} expert queries, {u.wall_seconds:.1f} s"])


def _curve_length(curve: list[dict[str, float]]) -> str:
    """How long training was, in what its curve counts: BC logs epochs, the RL methods rounds,
    DAgger the epochs of each round."""
    rounds = len({row["round"] for row in curve if "round" in row})
    epochs = sum("epoch" in row for row in curve)
    if not rounds:
        return f"{epochs} epochs"
    return f"{rounds} rounds ({epochs} epochs)" if epochs else f"{rounds} rounds"


def _agent_option(spec: str | None) -> Any:
    """``--agent module:Class``: the class of a policy of the user's own agent, or None."""
    from roadmimic import agents

    if spec is None:
        return None
    if not agents.is_entry_point(spec):
        raise UsageError(Problem(f"expected your agent as module:Class, got {spec!r}",
                                 where="--agent"))
    with _given_as("agent"):
        return agents.resolve_method(spec)


def cmd_evaluate(args: argparse.Namespace) -> Output:
    from roadmimic.bench.runs import training

    scenario = envs.load_scenario(args.name)
    result = training.evaluate(Path(args.policy_dir), args.name, split=_split(scenario, args.split),
                               episodes=args.episodes, seed=args.seed, out=Path(args.out),
                               agent_cls=_agent_option(args.agent))
    m = result["metrics"]
    return Output(result, [f"{args.out}: {result['method']} on {scenario.name}/{args.split}: "
                           f"collision rate {m['collision_rate']:.3f}, off-road "
                           f"{m['off_road_rate']:.3f}, progress {m['progress']:.3f}, agreement "
                           f"on own states {m['agreement_on_policy']:.3f}, on expert states "
                           f"{m['agreement_expert_states']:.3f}"])


# --- suites, boards, submissions ----------------------------------------------------------------


def _grid_text(summary: dict[str, Any]) -> list[str]:
    again = summary.get("measured_again")
    again = f" ({again} measured again from kept policies)" if again else ""
    return [f"{summary['ran']} runs done{again}, {summary['skipped']} skipped (already finished), "
            f"{len(summary['failed'])} failed, in {summary['wall_seconds']:.0f} s: "
            f"{summary['runs_dir']}"]


def cmd_run(args: argparse.Namespace) -> Output:
    from roadmimic.bench.boards import leaderboard
    from roadmimic.bench.grid import runner
    from roadmimic.bench.runs.suites import load_suite

    suite = load_suite(args.suite)
    out = Path(args.out or Path("out") / "suites" / suite.name)
    specs = runner.plan(suite, out, methods=_suite_methods(args.methods, suite),
                        seeds=args.seeds)
    if args.tiers is not None:
        chosen = _subset(args.tiers, [t.name for t in suite.tiers], "tier", suite, "--tiers")
        specs = [s for s in specs if s.tier is None or s.tier in chosen]
    if args.scenarios is not None:
        chosen = _subset(args.scenarios, [sc.name for sc in suite.scenarios], "scenario", suite,
                         "--scenarios")
        specs = [s for s in specs if s.scenario in chosen]
    summary = runner.run_grid(suite, specs, out, executor=args.executor, workers=args.workers,
                              address=args.address, log=_progress(args),
                              within=None if args.within is None else 60.0 * args.within)
    text = _grid_text(summary)
    if summary["left"]:
        n = len(summary["left"])
        pace = "" if summary["pace"] is None else \
            f" (at {summary['pace']:.2f}x the times of the runs like them on record)"
        text.append(f"{n} run{'s' if n != 1 else ''} left, expected to end past --within "
                    f"{args.within}{pace}: the same command makes them")
    if summary["failed"]:
        for run_id, reason in summary["failed"].items():
            _write(f"failed: {run_id}: {reason}", sys.stderr)
        return Output(summary, text, 1)
    if not args.no_board:
        board = Path(args.board or Path("leaderboards") / suite.name)
        leaderboard.update(suite.name, board, Path(summary["runs_dir"]))
        summary["board"] = str(board)
        text.append(f"board: {board / 'README.md'}")
    return Output(summary, text)


def cmd_leaderboard_build(args: argparse.Namespace) -> Output:
    from roadmimic.bench.boards import leaderboard
    from roadmimic.bench.runs.suites import load_suite

    suite = load_suite(args.suite)
    board = Path(args.out or Path("leaderboards") / suite.name)
    if args.runs:
        dirs = [Path(d) for d in args.runs]
    else:
        dirs = [d for d in (board / "runs", Path("out") / "suites" / suite.name / "runs")
                if d.is_dir()]
        if not dirs:
            raise UsageError(Problem(f"no runs for suite {suite.name} (run `roadmimic run "
                                     f"--suite {suite.name}` first, or pass --runs DIR)",
                                     where="--runs"))
    scenarios = (None if args.scenarios is None else
                 _subset(args.scenarios, [sc.name for sc in suite.scenarios], "scenario", suite,
                         "--scenarios"))
    results = leaderboard.build(suite.name, dirs, board, reps=args.reps, scenarios=scenarios)
    text = []
    for m in results["order"]:
        p, lo, hi = results["methods"][m]["headline"]
        text.append(f"{results['ranks'][m]:>3}  {m:20} {p:6.2f} [{lo:.2f}, {hi:.2f}]")
    text.append(f"board: {board / 'README.md'} ({len(results['runs'])} runs)")
    return Output({"board": str(board), "ranks": results["ranks"], "order": results["order"]},
                  text)


def cmd_submit(args: argparse.Namespace) -> Output:
    from roadmimic.bench.grid import submissions

    report = submissions.submit(Path(args.file), out=Path(args.out) if args.out else None,
                                executor=args.executor, workers=args.workers,
                                address=args.address, limits=_limits(args), log=_progress(args))
    return Output(report, [f"{report['submission']}: rank {report['rank']} on "
                           f"{report['board']}/README.md ({report['ran']} runs, "
                           f"{report['wall_seconds']:.0f} s)"])


def cmd_verify(args: argparse.Namespace) -> Output:
    from roadmimic.bench.grid import submissions

    report = submissions.verify(Path(args.directory), sample=args.sample, seed=args.seed,
                                agent=args.agent, limits=_limits(args), log=_progress(args))
    return Output(report, [f"{report['reproduced']} of {report['checked']} runs reproduced"],
                  0 if report["reproduced"] == report["checked"] else 1)


# --- parser ------------------------------------------------------------------------------------


def _add_scenarios(top: Any) -> None:
    sc = top.add_parser("scenarios", help="list, validate, show and preview scenarios")
    sub = sc.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = sub.add_parser("list", help="the default suite")
    _json_option(p)
    p.set_defaults(func=cmd_scenarios_list)
    p = sub.add_parser("validate", help="check scenario files; exit 2 naming every problem")
    p.add_argument("files", nargs="+", metavar="FILE")
    _json_option(p)
    p.set_defaults(func=cmd_scenarios_validate)
    p = sub.add_parser("show", help="print the resolved configuration of a split")
    _scenario_option(p)
    _json_option(p)
    p.set_defaults(func=cmd_scenarios_show)
    p = sub.add_parser("preview", help="render a short rollout (the expert, or --policy) to a GIF")
    _scenario_option(p)
    _out_option(p, metavar="FILE.gif")
    p.add_argument("--policy", default=None, metavar="POLICY_DIR",
                   help="a trained policy drives the agents instead of the expert")
    p.add_argument("--agent", default=None, metavar="MODULE:CLASS",
                   help="the code of a --policy of your own agent (never taken from the files)")
    p.add_argument("--steps", type=_whole("--steps", 1, 10_000), default=40, help="policy steps")
    _seed_option(p)
    _json_option(p)
    p.set_defaults(func=cmd_scenarios_preview)

    p = sub.add_parser("learnability", help="how well BC and k-NN copy the expert from its "
                                            "observation, as the data grows")
    _scenario_option(p)
    p.add_argument("--episodes", type=_whole_list("--episodes", 1, MAX_EPISODES),
                   default=[10, 40, 160], metavar="N,N,...",
                   help="demonstration episodes per size (default 10,40,160)")
    _episodes_option(p, name="--held-out", default=20)
    p.add_argument("--options", default=None, metavar="A,B",
                   help="opt-in observation blocks to switch on: "
                        + ", ".join(f"{o} ({' or '.join(only)})" if only else o
                                    for o, only in _option_backends().items()))
    _seed_option(p)
    _json_option(p)
    p.set_defaults(func=cmd_scenarios_learnability)


def _add_demos(top: Any) -> None:
    de = top.add_parser("demos", help="expert demonstration datasets")
    sub = de.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = sub.add_parser("generate", help="roll out the expert and write a dataset directory")
    _scenario_option(p)
    _episodes_option(p, required=True)
    _seed_option(p, required=True)
    _out_option(p, metavar="DIR")
    p.add_argument("--policy", default="expert", choices=sorted(DRIVERS),
                   help="who drives the controlled vehicles (default: the expert)")
    _force_option(p, "dataset")
    p.add_argument("--workers", type=_whole("--workers", 1, MAX_WORKERS), default=1,
                   help="sample episodes in this many processes (same dataset, byte for byte)")
    p.add_argument("--engine", choices=("fast", "stock"), default=None,
                   help="highway-env engine (default: the scenario's, fast)")
    _json_option(p)
    p.set_defaults(func=cmd_demos_generate)
    p = sub.add_parser("export", help="write a dataset in another library's format (Minari, "
                       "imitation, highD tracks)")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--format", choices=("minari", "imitation", "highd"), default="minari",
                   help="minari: a Minari dataset; imitation: imitation's trajectory format "
                        "(imitation.data.serialize.load reads it); highd: every vehicle's "
                        "track as highD recordings (demos import reads them)")
    _out_option(p, metavar="OUT_DIR")
    _force_option(p, "export")
    _json_option(p)
    p.set_defaults(func=cmd_demos_export)
    p = sub.add_parser("import", help="a dataset from highD-layout vehicle tracks, actions "
                       "inferred from the kinematics")
    p.add_argument("tracks", nargs="+", metavar="NN_tracks.csv",
                   help="recordings, each with its NN_recordingMeta.csv beside it")
    p.add_argument("--scenario", required=True, metavar="NAME",
                   help="a straight highway-env scenario whose observations to build")
    p.add_argument("--split", default="train")
    _out_option(p, metavar="OUT_DIR")
    _force_option(p, "dataset")
    _json_option(p)
    p.set_defaults(func=cmd_demos_import)
    p = sub.add_parser("check", help="verify datasets (checksums, schema, counts, values)")
    p.add_argument("dirs", nargs="+", metavar="DIR")
    _episodes_option(p, name="--relabel")
    _json_option(p)
    p.set_defaults(func=cmd_demos_check)


def _add_methods(top: Any) -> None:
    me = top.add_parser("methods", help="the imitation methods and baselines")
    sub = me.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = sub.add_parser("list", help="name, needs, action modes and a one-line summary")
    _json_option(p)
    p.set_defaults(func=cmd_methods_list)
    p = sub.add_parser("show", help="a method's settings (--set keys): type, default, meaning")
    p.add_argument("method", metavar="METHOD", help="a built-in method or your agent, "
                                                    "module:Class")
    _json_option(p)
    p.set_defaults(func=cmd_methods_show)

    p = top.add_parser("train", help="fit a method on demonstrations; write a policy directory")
    p.add_argument("method", metavar="METHOD",
                   help="a built-in method (roadmimic methods list) or your agent, module:Class")
    _scenario_option(p)
    p.add_argument("--demos", required=True, metavar="DIR")
    _out_option(p, metavar="DIR")
    _seed_option(p, required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a method setting (see the method's docstring), repeatable")
    p.add_argument("--budget", action="append", default=[], metavar="KEY=VALUE",
                   help="demo_transitions, env_steps or expert_queries, repeatable")
    _force_option(p, "policy directory")
    _json_option(p)
    p.set_defaults(func=cmd_train)

    p = top.add_parser("evaluate", help="run a policy closed-loop; write metrics JSON")
    p.add_argument("policy_dir", metavar="POLICY_DIR")
    _scenario_option(p)
    _episodes_option(p, required=True)
    _seed_option(p, required=True)
    _out_option(p, metavar="FILE.json", help="replaces only an earlier evaluation result")
    p.add_argument("--agent", default=None, metavar="MODULE:CLASS",
                   help="the code of a policy of your own agent (never taken from the files)")
    _json_option(p)
    p.set_defaults(func=cmd_evaluate)


def _add_benchmark(top: Any) -> None:
    p = top.add_parser("run", help="the main job: a suite's grid of runs, then its board")
    _suite_option(p)
    _methods_option(p)
    p.add_argument("--tiers", default=None, metavar="A,B",
                   help="a subset of the suite's budget tiers (the untiered methods always run)")
    p.add_argument("--scenarios", default=None, metavar="A,B",
                   help="a subset of the suite's scenarios")
    _executor_options(p)
    _out_option(p, metavar="DIR", required=False, help="default out/suites/<suite>")
    p.add_argument("--board", default=None, metavar="DIR", help="default leaderboards/<suite>")
    p.add_argument("--no-board", action="store_true", help="only the runs")
    p.add_argument("--within", type=_whole("--within", 1, 10**6), default=None,
                   metavar="MINUTES",
                   help="start only runs expected to end within MINUTES (by the longest "
                        "finished run of their kind, at this machine's pace against it); the "
                        "rest are left for a later run")
    _json_option(p)
    p.set_defaults(func=cmd_run)

    lb = top.add_parser("leaderboard", help="ranked boards from RunResults")
    sub = lb.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = sub.add_parser("build", help="README.md, results.json, index.html, runs/")
    _suite_option(p)
    p.add_argument("--runs", action="append", default=[], metavar="DIR",
                   help="RunResult directories, repeatable (default: the board's runs/ and "
                        "out/suites/<suite>/runs)")
    _out_option(p, metavar="DIR", required=False,
                help="default leaderboards/<suite>; replaces only a board")
    p.add_argument("--reps", type=_whole("--reps", 1, 100_000), default=2000,
                   help="bootstrap replicates")
    p.add_argument("--scenarios", default=None, metavar="A,B",
                   help="only the runs on these of the suite's scenarios (a suite run in parts: "
                        "the scenarios that are complete)")
    _json_option(p)
    p.set_defaults(func=cmd_leaderboard_build)

    p = top.add_parser("submit", help="validate, check and run a submission; add it to the board")
    p.add_argument("file", metavar="FILE.yaml")
    _executor_options(p)
    _limits_options(p)
    _out_option(p, metavar="DIR", required=False, help="default out/suites/<suite>")
    _json_option(p)
    p.set_defaults(func=cmd_submit)

    p = top.add_parser("verify", help="re-run a sample of a board's runs; do they reproduce?")
    p.add_argument("directory", metavar="DIR", help="a board or a runs directory")
    p.add_argument("--sample", type=_whole("--sample", 1, 10_000), default=2)
    _seed_option(p)
    p.add_argument("--agent", default=None, metavar="MODULE:CLASS",
                   help="the code to re-run submitted agents with (never taken from the files)")
    _limits_options(p)
    _json_option(p)
    p.set_defaults(func=cmd_verify)


def _add_perf(top: Any) -> None:
    pe = top.add_parser("perf", help="throughput figures against the raw simulator")
    sub = pe.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = sub.add_parser("env", help="env agent-steps/s vs the raw simulator, same run")
    _scenario_option(p)
    p.add_argument("--steps", type=_whole("--steps", 1, 10**6), default=200, help="policy steps")
    _seed_option(p)
    p.add_argument("--engine", choices=("fast", "stock"), default=None,
                   help="highway-env engine for the wrapper figures (default: the scenario's)")
    p.add_argument("--compare-stock", action="store_true",
                   help="highway-env: also the stock engine, same run (speedup = fast / stock)")
    p.add_argument("--repeats", type=_whole("--repeats", 1, 1000), default=1,
                   help="runs, interleaved; the figures are their medians")
    _json_option(p)
    p.set_defaults(func=cmd_perf_env)
    p = sub.add_parser("identity", help="highway-env: fast and stock engines, bit for bit")
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="highway-env scenarios (default: all of the suite's)")
    p.add_argument("--split", default="train")
    p.add_argument("--seeds", type=_whole("--seeds", 1, 10_000), default=20)
    p.add_argument("--steps", type=_whole("--steps", 1, 10**6), default=200,
                   help="policy steps per seed (episodes that end are followed by the next)")
    _seed_option(p, help="first seed")
    p.add_argument("--policy", default="expert,random", help="expert, random or both")
    _json_option(p)
    p.set_defaults(func=cmd_perf_identity)
    p = sub.add_parser("grid", help="a suite's grid: wall time per worker count, same run")
    _suite_option(p, default="smoke")
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--workers", type=_workers_list, default=[1, 2], metavar="N[,N...]")
    _methods_option(p)
    _json_option(p)
    p.set_defaults(func=cmd_perf_grid)
    p = sub.add_parser("sample", help="dataset sampling agent-steps/s per worker count")
    _scenario_option(p)
    p.add_argument("--workers", type=_workers_list, default=[1, 2], metavar="N[,N...]")
    _episodes_option(p, default=4)
    _seed_option(p)
    p.add_argument("--engine", choices=("fast", "stock"), default=None)
    _json_option(p)
    p.set_defaults(func=cmd_perf_sample)
    p = sub.add_parser("train", help="a method's training against its own sampling, same run")
    p.add_argument("method", metavar="METHOD")
    _scenario_option(p, split=False)
    p.add_argument("--workers", type=_workers_list, default=[1], metavar="N[,N...]",
                   help="processes stepping envs, the learner's included")
    p.add_argument("--envs-per-worker", type=_whole("--envs-per-worker", 1, 64), default=1)
    p.add_argument("--steps", type=_whole("--steps", 1, 10**8), default=20_000,
                   help="env agent-steps")
    _seed_option(p)
    _episodes_option(p, default=10, name="--demo-episodes")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a method setting, repeatable")
    _json_option(p)
    p.set_defaults(func=cmd_perf_train)
    p = sub.add_parser("peer", help="ours against the imitation library on CartPole, same run")
    p.add_argument("--python", default=".venv-imitation/bin/python",
                   help="an interpreter with imitation 1.0.1 (scripts/peer-imitation)")
    p.add_argument("--script", default=None,
                   help="the peer's script (default: the repository's "
                        "scripts/tools/peer_imitation.py)")
    p.add_argument("--methods", default=",".join(PEER_METHODS), metavar="A,B")
    p.add_argument("--dagger-steps", type=_whole("--dagger-steps", 1, 10**7), default=8_000)
    p.add_argument("--gail-max-steps", type=_whole("--gail-max-steps", 1, 10**8),
                   default=400_000)
    _seed_option(p)
    _json_option(p)
    p.set_defaults(func=cmd_perf_peer)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="roadmimic", description=__doc__.splitlines()[0])
    top = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (_add_scenarios, _add_demos, _add_methods, _add_benchmark, _add_perf):
        add(top)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command in ("train", "evaluate", "run", "submit", "verify", "perf"):
            import torch

            # the networks are small: extra threads only add overhead, and on a shared
            # machine they oversubscribe the cores
            torch.set_num_threads(1)
        out = args.func(args)
        emit(out, getattr(args, "json", False))
        return out.code
    except InputError as exc:
        for problem in exc.entries:
            print(f"roadmimic: error: {_message(problem)}", file=sys.stderr)
        if exc.entries and exc.entries[0].where == "<stdout>":
            _silence_stdout()
        return 2
    except KeyboardInterrupt:
        print("roadmimic: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _silence_stdout()
        return 0


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush cannot fail again."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


if __name__ == "__main__":
    sys.exit(main())
