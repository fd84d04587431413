"""``roadmimic perf env|identity|grid|sample|train|peer``: throughput figures against the raw
simulator, each measured in one run against its reference."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from roadmimic import envs
from roadmimic.bench.cli.common import (
    Output,
    UsageError,
    command,
    engine,
    episodes_option,
    given_as,
    group,
    highway_only,
    json_option,
    methods_option,
    progress,
    scenario_option,
    seed_option,
    split_of,
    suite_option,
    whole,
    workers_list,
)
from roadmimic.core.userinput import Problem

PEER_METHODS = ("bc", "dagger", "gail")


def add_parsers(top: Any) -> None:
    sub = group(top, "perf", help="throughput figures against the raw simulator")
    for add in (add_env, add_identity, add_grid, add_sample, add_train, add_peer):
        add(sub)


def add_env(sub: Any) -> None:
    p = command(sub, "env", cmd_env, torch=True,
                help="env agent-steps/s vs the raw simulator, same run")
    scenario_option(p)
    p.add_argument("--steps", type=whole("--steps", 1, 10**6), default=200, help="policy steps")
    seed_option(p)
    p.add_argument("--engine", choices=("fast", "stock"), default=None,
                   help="highway-env engine for the wrapper figures (default: the scenario's)")
    p.add_argument("--compare-stock", action="store_true",
                   help="highway-env: also the stock engine, same run (speedup = fast / stock)")
    p.add_argument("--repeats", type=whole("--repeats", 1, 1000), default=1,
                   help="runs, interleaved; the figures are their medians")
    json_option(p)


def cmd_env(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.perf import measure_env

    scenario = envs.load_scenario(args.name)
    split = split_of(scenario, args.split)
    if args.compare_stock:
        highway_only(scenario, "--compare-stock")
    result = measure_env(args.name, split=split, steps=args.steps, seed=args.seed,
                         compare_stock=args.compare_stock, repeats=args.repeats,
                         **engine(scenario, args.engine))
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


def add_identity(sub: Any) -> None:
    p = command(sub, "identity", cmd_identity, torch=True,
                help="highway-env: fast and stock engines, bit for bit")
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="highway-env scenarios (default: all of the suite's)")
    p.add_argument("--split", default="train")
    p.add_argument("--seeds", type=whole("--seeds", 1, 10_000), default=20)
    p.add_argument("--steps", type=whole("--steps", 1, 10**6), default=200,
                   help="policy steps per seed (episodes that end are followed by the next)")
    seed_option(p, help="first seed")
    p.add_argument("--policy", default="expert,random", help="expert, random or both")
    json_option(p)


def cmd_identity(args: argparse.Namespace) -> Output:
    from roadmimic.envs.highway.identity import POLICIES as HIGHWAY_POLICIES
    from roadmimic.envs.highway.identity import identity

    names = args.names or [s.name for s in envs.iter_scenarios() if s.backend == "highway"]
    policies = args.policy.split(",")
    bad = [p for p in policies if p not in HIGHWAY_POLICIES]
    if bad:
        raise UsageError(Problem(f"{bad[0]!r} is not one of {', '.join(HIGHWAY_POLICIES)}",
                                 where="--policy"))
    scenarios = [envs.load_scenario(name) for name in names]
    for scenario in scenarios:
        highway_only(scenario, "perf identity")
        split_of(scenario, args.split)
    say = progress(args)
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
            say(f"{scenario.name}/{policy}: {result['seeds']} seeds, "
                     f"{result['policy_steps']} policy steps, {result['episodes']} episodes, "
                     f"{result['agent_steps']} agent-steps: {verdict}")
            if result["mismatch"] is not None:
                break
        if results[-1]["mismatch"] is not None:
            break
    return Output(results, [], 0 if all(r["mismatch"] is None for r in results) else 1)


def add_grid(sub: Any) -> None:
    p = command(sub, "grid", cmd_grid, torch=True,
                help="a suite's grid: wall time per worker count, same run")
    suite_option(p, default="smoke")
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--workers", type=workers_list, default=[1, 2], metavar="N[,N...]")
    methods_option(p)
    json_option(p)


def cmd_grid(args: argparse.Namespace) -> Output:
    from roadmimic.bench.grid.specs import subset
    from roadmimic.bench.harness.perf import measure_grid
    from roadmimic.bench.runs.suites import load_suite

    suite = load_suite(args.suite)
    methods = (None if args.methods is None
               else subset(args.methods, suite.methods, "method", suite, "methods"))
    results = measure_grid(args.suite, executor=args.executor, workers=args.workers,
                           methods=methods, seeds=args.seeds)
    return Output(results, [f"{r['suite']} ({r['runs']} runs), {r['executor']} executor, "
                            f"{r['workers']} worker(s): {r['seconds']:.1f} s, "
                            f"{r['runs_per_minute']:.1f} runs/min, speedup {r['speedup']:.2f}"
                            for r in results])


def add_sample(sub: Any) -> None:
    p = command(sub, "sample", cmd_sample, torch=True,
                help="dataset sampling agent-steps/s per worker count")
    scenario_option(p)
    p.add_argument("--workers", type=workers_list, default=[1, 2], metavar="N[,N...]")
    episodes_option(p, default=4)
    seed_option(p)
    p.add_argument("--engine", choices=("fast", "stock"), default=None)
    json_option(p)


def cmd_sample(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.perf import measure_sampling

    scenario = envs.load_scenario(args.name)
    results = measure_sampling(args.name, split=split_of(scenario, args.split),
                               episodes=args.episodes, seed=args.seed, workers=args.workers,
                               **engine(scenario, args.engine))
    return Output(results, [f"{r['scenario']}: {r['workers']} worker(s): "
                            f"{r['agent_steps_per_s']:.0f} agent-steps/s ({r['transitions']} "
                            f"transitions, {r['episodes']} episodes, {r['seconds']:.1f} s)"
                            for r in results])


def add_train(sub: Any) -> None:
    p = command(sub, "train", cmd_train, torch=True,
                help="a method's training against its own sampling, same run")
    p.add_argument("method", metavar="METHOD")
    scenario_option(p, split=False)
    p.add_argument("--workers", type=workers_list, default=[1], metavar="N[,N...]",
                   help="processes stepping envs, the learner's included")
    p.add_argument("--envs-per-worker", type=whole("--envs-per-worker", 1, 64), default=1)
    p.add_argument("--steps", type=whole("--steps", 1, 10**8), default=20_000,
                   help="env agent-steps")
    seed_option(p)
    episodes_option(p, default=10, name="--demo-episodes")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a method setting, repeatable")
    json_option(p)


def cmd_train(args: argparse.Namespace) -> Output:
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
    with given_as("settings"):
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


def add_peer(sub: Any) -> None:
    p = command(sub, "peer", cmd_peer, torch=True,
                help="ours against the imitation library on CartPole, same run")
    p.add_argument("--python", default=".venv-imitation/bin/python",
                   help="an interpreter with imitation 1.0.1 (scripts/peer-imitation)")
    p.add_argument("--script", default=None,
                   help="the peer's script (default: the repository's "
                        "scripts/tools/peer_imitation.py)")
    p.add_argument("--methods", default=",".join(PEER_METHODS), metavar="A,B")
    p.add_argument("--dagger-steps", type=whole("--dagger-steps", 1, 10**7), default=8_000)
    p.add_argument("--gail-max-steps", type=whole("--gail-max-steps", 1, 10**8),
                   default=400_000)
    seed_option(p)
    json_option(p)


def cmd_peer(args: argparse.Namespace) -> Output:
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
