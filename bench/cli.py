"""The ``roadmimic`` command line.

Exit codes: 0 success; 2 bad input (scenario files, dataset directories, arguments), one line per
problem on stderr and no traceback; 1 a bug (with its traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from roadmimic import envs
from roadmimic.agents.data import datasets
from roadmimic.agents.data.drivers import DRIVERS
from roadmimic.bench.leaderboard import LeaderboardError
from roadmimic.bench.submissions import SubmissionError
from roadmimic.bench.suites import SuiteError
from roadmimic.bench.training import TrainingError
from roadmimic.envs.scenario import ScenarioError


class UsageError(ValueError):
    """Bad command-line input; the message is the one line shown."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        raise UsageError(f"{self.prog}: {message}")


def _positive(name: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            message = f"{name} must be a whole number, got {text!r}"
            raise argparse.ArgumentTypeError(message) from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {value}")
        return value
    return parse


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be a whole number, got {text!r}") from None
    if not 0 <= value < 2**31:
        raise argparse.ArgumentTypeError(f"--seed must be in [0, 2^31), got {value}")
    return value


def _split(scenario: envs.Scenario, split: str) -> str:
    if split not in scenario.splits:
        raise UsageError(f"--split: scenario {scenario.name} has no split {split!r} "
                         f"(have {', '.join(scenario.splits)})")
    return split


def _print_json(data: Any) -> None:
    print(json.dumps(data, indent=2, sort_keys=True))


# --- scenarios --------------------------------------------------------------------------------


def cmd_scenarios_list(args: argparse.Namespace) -> int:
    rows = [{"name": s.name, "backend": s.backend, "splits": list(s.splits),
             "action": s.action_mode, "max_agents": s.max_agents, "file": str(s.file),
             "hash": s.hash, "description": s.description} for s in envs.iter_scenarios()]
    if args.json:
        _print_json(rows)
        return 0
    print(f"{'name':<14}{'backend':<9}{'action':<13}{'agents':>6}  splits")
    for r in rows:
        print(f"{r['name']:<14}{r['backend']:<9}{r['action']:<13}{r['max_agents']:>6}  "
              f"{', '.join(r['splits'])}")
    return 0


def cmd_scenarios_validate(args: argparse.Namespace) -> int:
    problems: list[str] = []
    for file in args.files:
        try:
            scenario = envs.load_scenario(Path(file))
        except ScenarioError as exc:
            problems.extend(exc.problems)
        else:
            print(f"{file}: ok ({scenario.name}, {scenario.backend}, splits "
                  f"{', '.join(scenario.splits)}, hash {scenario.hash})")
    if problems:
        raise ScenarioError(problems)
    return 0


def cmd_scenarios_show(args: argparse.Namespace) -> int:
    scenario = envs.load_scenario(args.name)
    cfg = scenario.config(_split(scenario, args.split))
    cfg["hash"] = scenario.hash
    if args.json:
        _print_json(cfg)
    else:
        import yaml

        print(yaml.safe_dump(cfg, sort_keys=False), end="")
    return 0


def cmd_scenarios_preview(args: argparse.Namespace) -> int:
    from roadmimic.bench.preview import preview

    scenario = envs.load_scenario(args.name)
    if Path(args.out).suffix.lower() != ".gif":
        raise UsageError(f"--out: expected a .gif file name, got {args.out}")
    frames = preview(args.name, Path(args.out), split=_split(scenario, args.split),
                     steps=args.steps, seed=args.seed)
    print(f"wrote {args.out} ({frames} frames)")
    return 0


def cmd_scenarios_learnability(args: argparse.Namespace) -> int:
    """Ceilings of BC and k-nearest neighbours on held-out expert states (bench/learnability)."""
    import torch

    from roadmimic.bench import learnability

    torch.set_num_threads(1)  # small networks: more threads only oversubscribe the cores

    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)
    try:
        sizes = [int(n) for n in args.episodes.split(",")]
    except ValueError:
        raise UsageError(f"--episodes: expected whole numbers like 10,40,160, got "
                         f"{args.episodes!r}") from None
    if not sizes or min(sizes) < 1:
        raise UsageError(f"--episodes: every size must be >= 1, got {args.episodes!r}")

    def progress(message: str) -> None:
        if not args.json:
            print(message, file=sys.stderr)

    options = [o.strip() for o in args.options.split(",") if o.strip()] if args.options else []
    if options:  # a bad name is refused by the scenario schema, naming the field
        scenario = envs.load_scenario(args.name, observation={o: True for o in options})
    report = learnability.learnability(args.name, episodes=sizes, held_out=args.held_out,
                                       seed=args.seed, split=split, options=options,
                                       progress=progress)
    if args.json:
        _print_json(report)
    else:
        print(learnability.render(report), end="")
    return 0


# --- demonstrations ---------------------------------------------------------------------------


def cmd_demos_generate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)

    def progress(it):
        return tqdm(it, desc=f"{scenario.name}/{split}", unit="episode", file=sys.stderr,
                    disable=None, total=args.episodes)

    result = datasets.generate(args.name, split=split, episodes=args.episodes, seed=args.seed,
                               out=Path(args.out), policy=args.policy, force=args.force,
                               progress=progress, workers=args.workers,
                               **_engine(scenario, args.engine))
    _summary_line(result.path, result.metadata)
    return 0


def _summary_line(path: Path, meta: dict[str, Any]) -> None:
    c, s = meta["counts"], meta.get("summary", {})
    print(f"{path}: {meta['scenario']['name']}/{meta['split']} {meta['policy']}: "
          f"{c['episodes']} episodes, {c['transitions']} transitions, {c['agents']} agents, "
          f"collision rate {s.get('collision_rate', float('nan')):.3f}, "
          f"mean speed {s.get('mean_speed', float('nan')):.2f} m/s")


def cmd_demos_check(args: argparse.Namespace) -> int:
    problems = []
    results = []
    for directory in args.dirs:
        try:
            meta = datasets.check(Path(directory))
            entry = {"path": directory, "ok": True, "counts": meta["counts"],
                     "summary": meta.get("summary", {})}
            if args.relabel:
                entry["relabel"] = datasets.relabel(Path(directory), episodes=args.relabel)
        except datasets.DatasetError as exc:
            problems.append(str(exc))
            continue
        results.append(entry)
        if not args.json:
            _summary_line(Path(directory), meta)
            if args.relabel:
                r = entry["relabel"]
                print(f"  relabel: {r['exact']:.4f} exact over {r['states']} states, "
                      f"max |diff| {r['max_abs_diff']:.2e}")
    if args.json:
        _print_json(results)
    if problems:
        raise datasets.DatasetError("\n".join(problems))
    return 0


# --- performance ------------------------------------------------------------------------------


def _engine(scenario: envs.Scenario, engine: str | None) -> dict[str, str]:
    """``--engine`` as a scenario override; refused on scenarios that have one engine only."""
    if engine is None:
        return {}
    _highway_only(scenario, "--engine")
    return {"engine": engine}


def _highway_only(scenario: envs.Scenario, option: str) -> None:
    if scenario.backend != "highway":
        raise UsageError(f"{option}: scenario {scenario.name} runs on {scenario.backend}; only "
                         "highway-env scenarios have a fast and a stock engine")


def _workers(text: str) -> list[int]:
    try:
        counts = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers must be whole numbers separated by commas, "
                                         f"got {text!r}") from None
    if not counts or min(counts) < 1:
        raise argparse.ArgumentTypeError(f"--workers must be >= 1, got {text!r}")
    return counts


def cmd_perf_env(args: argparse.Namespace) -> int:
    from roadmimic.bench.perf import measure_env

    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)
    if args.compare_stock:
        _highway_only(scenario, "--compare-stock")
    result = measure_env(args.name, split=split, steps=args.steps, seed=args.seed,
                         compare_stock=args.compare_stock, **_engine(scenario, args.engine))
    if args.json:
        _print_json(result)
        return 0
    print(f"{result['scenario']}: wrapper {result['wrapper_agent_steps_per_s']:.0f} "
          f"agent-steps/s, raw {result['raw_agent_steps_per_s']:.0f} agent-steps/s, "
          f"ratio raw/wrapper {result['ratio']:.2f}")
    if args.compare_stock:
        print(f"{result['scenario']}: fast {result['fast_agent_steps_per_s']:.0f} agent-steps/s, "
              f"stock {result['stock_agent_steps_per_s']:.0f} agent-steps/s, "
              f"speed-up {result['speedup']:.1f}x")
    return 0


def cmd_perf_identity(args: argparse.Namespace) -> int:
    from roadmimic.bench.perf import HIGHWAY_POLICIES, identity

    names = args.names or [s.name for s in envs.iter_scenarios() if s.backend == "highway"]
    policies = args.policy.split(",")
    bad = [p for p in policies if p not in HIGHWAY_POLICIES]
    if bad:
        raise UsageError(f"--policy: {bad[0]!r} is not one of {', '.join(HIGHWAY_POLICIES)}")
    scenarios = [envs.load_scenario(name) for name in names]
    for scenario in scenarios:
        _highway_only(scenario, "perf identity")
        _split(scenario, args.split)
    results = []
    for scenario in scenarios:
        for policy in policies:
            result = identity(str(scenario.file), policy=policy, seeds=args.seeds,
                              steps=args.steps, split=args.split, first_seed=args.seed)
            result["scenario"] = scenario.name
            results.append(result)
            if not args.json:
                m = result["mismatch"]
                verdict = "identical" if m is None else (
                    f"DIFFERENT at seed {m['seed']} step {m['step']}: {m['field']} [{m['key']}]")
                print(f"{scenario.name}/{policy}: {result['seeds']} seeds, "
                      f"{result['policy_steps']} policy steps, {result['episodes']} episodes, "
                      f"{result['agent_steps']} agent-steps: {verdict}", flush=True)
            if result["mismatch"] is not None:
                break
        if results[-1]["mismatch"] is not None:
            break
    if args.json:
        _print_json(results)
    return 0 if all(r["mismatch"] is None for r in results) else 1


def cmd_perf_sample(args: argparse.Namespace) -> int:
    from roadmimic.bench.perf import measure_sampling

    scenario = envs.load_scenario(args.name)
    results = measure_sampling(args.name, split=_split(scenario, args.split),
                               episodes=args.episodes, seed=args.seed, workers=args.workers,
                               **_engine(scenario, args.engine))
    if args.json:
        _print_json(results)
        return 0
    for r in results:
        print(f"{r['scenario']}: {r['workers']} worker(s): {r['agent_steps_per_s']:.0f} "
              f"agent-steps/s ({r['transitions']} transitions, {r['episodes']} episodes, "
              f"{r['seconds']:.1f} s)")
    return 0


def cmd_perf_grid(args: argparse.Namespace) -> int:
    from roadmimic.bench.perf import measure_grid
    from roadmimic.bench.suites import load_suite

    suite = load_suite(args.suite)
    results = measure_grid(args.suite, executor=args.executor, workers=args.workers,
                           methods=_methods_option(args.methods, suite), seeds=args.seeds)
    if args.json:
        _print_json(results)
        return 0
    for r in results:
        print(f"{r['suite']} ({r['runs']} runs), {r['executor']} executor, {r['workers']} "
              f"worker(s): {r['seconds']:.1f} s, {r['runs_per_minute']:.1f} runs/min, speedup "
              f"{r['speedup']:.2f}")
    return 0


# --- methods, training, evaluation -------------------------------------------------------------


def cmd_methods_list(args: argparse.Namespace) -> int:
    from roadmimic import agents

    rows = [{"name": name, "needs": sorted(cls.needs), "action_modes": list(cls.action_modes),
             "summary": cls.summary} for name, cls in agents.METHODS.items()]
    if args.json:
        _print_json(rows)
    else:
        for r in rows:
            print(f"{r['name']:18} needs {', '.join(r['needs']) or 'nothing':45} {r['summary']}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from roadmimic import agents
    from roadmimic.bench import training

    if args.method not in agents.METHODS:
        raise UsageError(f"METHOD: unknown method {args.method!r} "
                         f"(known: {', '.join(agents.METHODS)})")
    scenario = envs.load_scenario(args.name)
    split = _split(scenario, args.split)
    settings = training.parse_assignments(args.set, "--set")
    budget = training.parse_budget(args.budget)
    bar = tqdm(desc=f"{args.method} on {scenario.name}", unit="epoch", file=sys.stderr,
               disable=None)

    def progress(row: dict[str, float]) -> None:
        bar.update(1)
        bar.set_postfix({k: f"{v:.3g}" for k, v in row.items() if k not in ("epoch", "round")})

    try:
        agent = training.train(args.method, args.name, demos=Path(args.demos), out=Path(args.out),
                               seed=args.seed, split=split, settings=settings, budget=budget,
                               force=args.force, progress=progress)
    finally:
        bar.close()
    u = agent.usage
    print(f"{args.out}: {agent.name} on {scenario.name}/{split}: {len(agent.curve)} epochs/rounds, "
          f"{u.demo_transitions} demo transitions, {u.env_steps} env agent-steps, "
          f"{u.expert_queries} expert queries, {u.wall_seconds:.1f} s")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from roadmimic.bench import training

    scenario = envs.load_scenario(args.name)
    result = training.evaluate(Path(args.policy_dir), args.name, split=_split(scenario, args.split),
                               episodes=args.episodes, seed=args.seed)
    training.write_json(Path(args.out), result)
    m = result["metrics"]
    print(f"{args.out}: {result['method']} on {scenario.name}/{args.split}: collision rate "
          f"{m['collision_rate']:.3f}, off-road {m['off_road_rate']:.3f}, progress "
          f"{m['progress']:.3f}, agreement on own states {m['agreement_on_policy']:.3f}, "
          f"on expert states {m['agreement_expert_states']:.3f}")
    return 0


# --- suites, boards, submissions --------------------------------------------------------------


def _methods_option(text: str | None, suite: Any) -> list[str] | None:
    if text is None:
        return None
    chosen = [m.strip() for m in text.split(",") if m.strip()]
    unknown = [m for m in chosen if m not in suite.methods]
    if not chosen or unknown:
        raise UsageError(f"--methods: {unknown[0] if unknown else text!r} is not a method of "
                         f"suite {suite.name} (has: {', '.join(suite.methods)})")
    return chosen


def cmd_run(args: argparse.Namespace) -> int:
    from roadmimic.bench import leaderboard, runner
    from roadmimic.bench.suites import load_suite

    suite = load_suite(args.suite)
    out = Path(args.out or Path("out") / "suites" / suite.name)
    methods = _methods_option(args.methods, suite)
    specs = runner.plan(suite, out, methods=methods, seeds=args.seeds)
    summary = runner.run_grid(suite, specs, out, executor=args.executor, workers=args.workers,
                              address=args.address)
    print(f"{summary['ran']} runs done, {summary['skipped']} skipped (already finished), "
          f"{len(summary['failed'])} failed, in {summary['wall_seconds']:.0f} s: "
          f"{summary['runs_dir']}")
    if summary["failed"]:
        print("failed: " + ", ".join(summary["failed"]), file=sys.stderr)
        return 1
    if not args.no_board:
        board = Path(args.board or Path("leaderboards") / suite.name)
        # the board's own runs first (submissions stay on it), this grid's replace same ids
        dirs = [d for d in (board / "runs", Path(summary["runs_dir"])) if d.is_dir()]
        leaderboard.build(suite.name, dirs, board)
        print(f"board: {board / 'README.md'}")
    return 0


def cmd_leaderboard_build(args: argparse.Namespace) -> int:
    from roadmimic.bench import leaderboard
    from roadmimic.bench.suites import load_suite

    suite = load_suite(args.suite)
    board = Path(args.out or Path("leaderboards") / suite.name)
    if args.runs:
        dirs = [Path(d) for d in args.runs]
    else:
        dirs = [d for d in (board / "runs", Path("out") / "suites" / suite.name / "runs")
                if d.is_dir()]
        if not dirs:
            raise UsageError(f"--runs: no runs for suite {suite.name} (run `roadmimic run "
                             f"--suite {suite.name}` first, or pass --runs DIR)")
    results = leaderboard.build(suite.name, dirs, board, reps=args.reps)
    for m in results["order"]:
        p, lo, hi = results["methods"][m]["headline"]
        print(f"{results['ranks'][m]:>3}  {m:20} {p:6.2f} [{lo:.2f}, {hi:.2f}]")
    print(f"board: {board / 'README.md'} ({len(results['runs'])} runs)")
    return 0


def cmd_submit(args: argparse.Namespace) -> int:
    from roadmimic.bench import submissions

    report = submissions.submit(Path(args.file), out=Path(args.out) if args.out else None,
                                executor=args.executor, workers=args.workers,
                                address=args.address)
    print(f"{report['submission']}: rank {report['rank']} on {report['board']}/README.md "
          f"({report['ran']} runs, {report['wall_seconds']:.0f} s)")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from roadmimic.bench import submissions

    report = submissions.verify(Path(args.directory), sample=args.sample, seed=args.seed)
    print(f"{report['reproduced']} of {report['checked']} runs reproduced")
    return 0 if report["reproduced"] == report["checked"] else 1


def _executor_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--workers", type=_positive("--workers"), default=1,
                   help="runs at once (local processes, or CPUs of a local Ray cluster)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address for ray.init (default: start a local cluster)")


# --- parser -----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="roadmimic", description=__doc__.splitlines()[0])
    top = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sc = top.add_parser("scenarios", help="list, validate, show and preview scenarios")
    sc_sub = sc.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = sc_sub.add_parser("list", help="the default suite")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_scenarios_list)
    p = sc_sub.add_parser("validate", help="check scenario files; exit 2 naming every problem")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.set_defaults(func=cmd_scenarios_validate)
    p = sc_sub.add_parser("show", help="print the resolved configuration of a split")
    p.add_argument("name", metavar="NAME")
    p.add_argument("--split", default="train")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_scenarios_show)
    p = sc_sub.add_parser("preview", help="render a short expert rollout to a GIF")
    p.add_argument("name", metavar="NAME")
    p.add_argument("--split", default="train")
    p.add_argument("--out", required=True, metavar="FILE.gif")
    p.add_argument("--steps", type=_positive("--steps"), default=40, help="policy steps")
    p.add_argument("--seed", type=_seed, default=0)
    p.set_defaults(func=cmd_scenarios_preview)

    p = sc_sub.add_parser("learnability", help="how well BC and k-NN copy the expert from its "
                                               "observation, as the data grows")
    p.add_argument("name", metavar="NAME")
    p.add_argument("--episodes", default="10,40,160", metavar="N,N,...",
                   help="demonstration episodes per size (default 10,40,160)")
    p.add_argument("--held-out", type=_positive("--held-out"), default=20, metavar="EPISODES",
                   help="held-out expert episodes the learners are scored on (default 20)")
    p.add_argument("--options", default=None, metavar="A,B",
                   help="opt-in observation blocks to switch on: lane_neighbours, lane_end, "
                        "route, signals (SUMO)")
    p.add_argument("--split", default="train")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_scenarios_learnability)

    de = top.add_parser("demos", help="expert demonstration datasets")
    de_sub = de.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = de_sub.add_parser("generate", help="roll out the expert and write a dataset directory")
    p.add_argument("name", metavar="NAME")
    p.add_argument("--split", default="train")
    p.add_argument("--episodes", type=_positive("--episodes"), required=True)
    p.add_argument("--seed", type=_seed, required=True)
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--policy", default="expert", choices=sorted(DRIVERS),
                   help="who drives the controlled vehicles (default: the expert)")
    p.add_argument("--force", action="store_true", help="replace an existing dataset")
    p.add_argument("--workers", type=_positive("--workers"), default=1,
                   help="sample episodes in this many processes (same dataset, byte for byte)")
    p.add_argument("--engine", choices=("fast", "stock"), default=None,
                   help="highway-env engine (default: the scenario's, fast)")
    p.set_defaults(func=cmd_demos_generate)
    p = de_sub.add_parser("check", help="verify datasets (checksums, schema, counts)")
    p.add_argument("dirs", nargs="+", metavar="DIR")
    p.add_argument("--relabel", type=_positive("--relabel"), metavar="EPISODES", default=None,
                   help="also replay this many episodes and compare expert labels")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demos_check)

    me = top.add_parser("methods", help="the imitation methods and baselines")
    me_sub = me.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = me_sub.add_parser("list", help="name, needs, action modes and a one-line summary")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_methods_list)

    p = top.add_parser("train", help="fit a method on demonstrations; write a policy directory")
    p.add_argument("method", metavar="METHOD")
    p.add_argument("name", metavar="NAME", help="scenario name or file")
    p.add_argument("--demos", required=True, metavar="DIR")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--seed", type=_seed, required=True)
    p.add_argument("--split", default="train")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a method setting (see the method's docstring), repeatable")
    p.add_argument("--budget", action="append", default=[], metavar="KEY=VALUE",
                   help="demo_transitions, env_steps or expert_queries, repeatable")
    p.add_argument("--force", action="store_true", help="replace an existing policy directory")
    p.set_defaults(func=cmd_train)

    p = top.add_parser("evaluate", help="run a policy closed-loop; write metrics JSON")
    p.add_argument("policy_dir", metavar="POLICY_DIR")
    p.add_argument("name", metavar="NAME", help="scenario name or file")
    p.add_argument("--split", default="train")
    p.add_argument("--episodes", type=_positive("--episodes"), required=True)
    p.add_argument("--seed", type=_seed, required=True)
    p.add_argument("--out", required=True, metavar="FILE.json")
    p.set_defaults(func=cmd_evaluate)

    p = top.add_parser("run", help="the main job: a suite's grid of runs, then its board")
    p.add_argument("--suite", required=True, help="smoke, quick, standard or a suite file")
    p.add_argument("--methods", default=None, metavar="A,B", help="a subset of the suite's")
    p.add_argument("--seeds", type=_positive("--seeds"), default=None,
                   help="seeds per (scenario, method) (default: the suite's)")
    _executor_options(p)
    p.add_argument("--out", default=None, metavar="DIR", help="default out/suites/<suite>")
    p.add_argument("--board", default=None, metavar="DIR", help="default leaderboards/<suite>")
    p.add_argument("--no-board", action="store_true", help="only the runs")
    p.set_defaults(func=cmd_run)

    lb = top.add_parser("leaderboard", help="ranked boards from RunResults")
    lb_sub = lb.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = lb_sub.add_parser("build", help="README.md, results.json, index.html, runs/")
    p.add_argument("--suite", required=True)
    p.add_argument("--runs", action="append", default=[], metavar="DIR",
                   help="RunResult directories, repeatable (default: the board's runs/ and "
                        "out/suites/<suite>/runs)")
    p.add_argument("--out", default=None, metavar="DIR", help="default leaderboards/<suite>")
    p.add_argument("--reps", type=_positive("--reps"), default=2000, help="bootstrap replicates")
    p.set_defaults(func=cmd_leaderboard_build)

    p = top.add_parser("submit", help="validate, check and run a submission; add it to the board")
    p.add_argument("file", metavar="FILE.yaml")
    _executor_options(p)
    p.add_argument("--out", default=None, metavar="DIR", help="default out/suites/<suite>")
    p.set_defaults(func=cmd_submit)

    p = top.add_parser("verify", help="re-run a sample of a board's runs; do they reproduce?")
    p.add_argument("directory", metavar="DIR", help="a board or a runs directory")
    p.add_argument("--sample", type=_positive("--sample"), default=2)
    p.add_argument("--seed", type=_seed, default=0)
    p.set_defaults(func=cmd_verify)

    pe = top.add_parser("perf", help="throughput figures against the raw simulator")
    pe_sub = pe.add_subparsers(dest="action", required=True, parser_class=_Parser)
    p = pe_sub.add_parser("env", help="env agent-steps/s vs the raw simulator, same run")
    p.add_argument("name", metavar="NAME")
    p.add_argument("--split", default="train")
    p.add_argument("--steps", type=_positive("--steps"), default=200, help="policy steps")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--engine", choices=("fast", "stock"), default=None,
                   help="highway-env engine for the wrapper figures (default: the scenario's)")
    p.add_argument("--compare-stock", action="store_true",
                   help="highway-env: also the stock engine, same run (speedup = fast / stock)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_perf_env)
    p = pe_sub.add_parser("identity", help="highway-env: fast and stock engines, bit for bit")
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="highway-env scenarios (default: all of the suite's)")
    p.add_argument("--split", default="train")
    p.add_argument("--seeds", type=_positive("--seeds"), default=20)
    p.add_argument("--steps", type=_positive("--steps"), default=200,
                   help="policy steps per seed (episodes that end are followed by the next)")
    p.add_argument("--seed", type=_seed, default=0, help="first seed")
    p.add_argument("--policy", default="expert,random", help="expert, random or both")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_perf_identity)
    p = pe_sub.add_parser("grid", help="a suite's grid: wall time per worker count, same run")
    p.add_argument("--suite", default="smoke")
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--workers", type=_workers, default=[1, 2], metavar="N[,N...]")
    p.add_argument("--methods", default=None, metavar="A,B")
    p.add_argument("--seeds", type=_positive("--seeds"), default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_perf_grid)
    p = pe_sub.add_parser("sample", help="dataset sampling agent-steps/s per worker count")
    p.add_argument("name", metavar="NAME")
    p.add_argument("--split", default="train")
    p.add_argument("--workers", type=_workers, default=[1, 2], metavar="N[,N...]")
    p.add_argument("--episodes", type=_positive("--episodes"), default=4)
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--engine", choices=("fast", "stock"), default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_perf_sample)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command in ("train", "evaluate", "run", "submit", "verify"):
            import torch

            # the networks are small: extra threads only add overhead, and on a shared
            # machine they oversubscribe the cores
            torch.set_num_threads(1)
        return args.func(args)
    except (UsageError, ScenarioError, datasets.DatasetError, TrainingError, SuiteError,
            LeaderboardError, SubmissionError) as exc:
        for line in str(exc).splitlines():
            print(f"roadmimic: error: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("roadmimic: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
