"""``roadmimic methods list|show``, ``train`` and ``evaluate``: the methods, fitting one on
demonstrations, and running a policy closed-loop."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from roadmimic import envs
from roadmimic.bench.cli.common import (
    Output,
    UsageError,
    agent_option,
    command,
    episodes_option,
    force_option,
    given_as,
    group,
    json_option,
    out_option,
    scenario_option,
    seed_option,
    split_of,
)
from roadmimic.core.userinput import Problem


def add_parsers(top: Any) -> None:
    sub = group(top, "methods", help="the imitation methods and baselines")
    add_list(sub)
    add_show(sub)
    add_train(top)
    add_evaluate(top)


def add_list(sub: Any) -> None:
    p = command(sub, "list", cmd_list, help="name, needs, action modes and a one-line summary")
    json_option(p)


def cmd_list(args: argparse.Namespace) -> Output:
    from roadmimic import agents

    rows = [{"name": name, "needs": sorted(cls.needs), "action_modes": list(cls.action_modes),
             "summary": cls.summary} for name, cls in agents.METHODS.items()]
    text = [f"{'method':18} {'needs':45} {'action modes':24} summary"]
    text += [f"{r['name']:18} {', '.join(r['needs']) or 'nothing':45} "
             f"{', '.join(r['action_modes']):24} {r['summary']}" for r in rows]
    return Output(rows, text)


def add_show(sub: Any) -> None:
    p = command(sub, "show", cmd_show,
                help="a method's settings (--set keys): type, default, meaning")
    p.add_argument("method", metavar="METHOD", help="a built-in method or your agent, "
                                                    "module:Class")
    json_option(p)


def cmd_show(args: argparse.Namespace) -> Output:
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
    with given_as("method"):
        return agents.resolve_method(spec)


def add_train(top: Any) -> None:
    p = command(top, "train", cmd_train, torch=True,
                help="fit a method on demonstrations; write a policy directory")
    p.add_argument("method", metavar="METHOD",
                   help="a built-in method (roadmimic methods list) or your agent, module:Class")
    scenario_option(p)
    p.add_argument("--demos", required=True, metavar="DIR")
    out_option(p, metavar="DIR")
    seed_option(p, required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a method setting (see the method's docstring), repeatable")
    p.add_argument("--budget", action="append", default=[], metavar="KEY=VALUE",
                   help="demo_transitions, env_steps or expert_queries, repeatable")
    force_option(p, "policy directory")
    json_option(p)


def cmd_train(args: argparse.Namespace) -> Output:
    from tqdm import tqdm

    from roadmimic.bench.runs import training

    method = _method(args.method)
    scenario = envs.load_scenario(args.name)
    split = split_of(scenario, args.split)
    with given_as("settings"):
        settings = training.parse_assignments(args.set)
        training.method_settings(method, dict(settings))
    with given_as("budget"):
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


def add_evaluate(top: Any) -> None:
    p = command(top, "evaluate", cmd_evaluate, torch=True,
                help="run a policy closed-loop; write metrics JSON")
    p.add_argument("policy_dir", metavar="POLICY_DIR")
    scenario_option(p)
    episodes_option(p, required=True)
    seed_option(p, required=True)
    out_option(p, metavar="FILE.json", help="replaces only an earlier evaluation result")
    p.add_argument("--agent", default=None, metavar="MODULE:CLASS",
                   help="the code of a policy of your own agent (never taken from the files)")
    json_option(p)


def cmd_evaluate(args: argparse.Namespace) -> Output:
    from roadmimic.bench.runs import training

    scenario = envs.load_scenario(args.name)
    result = training.evaluate(Path(args.policy_dir), args.name,
                               split=split_of(scenario, args.split), episodes=args.episodes,
                               seed=args.seed, out=Path(args.out),
                               agent_cls=agent_option(args.agent))
    m = result["metrics"]
    return Output(result, [f"{args.out}: {result['method']} on {scenario.name}/{args.split}: "
                           f"collision rate {m['collision_rate']:.3f}, off-road "
                           f"{m['off_road_rate']:.3f}, progress {m['progress']:.3f}, agreement "
                           f"on own states {m['agreement_on_policy']:.3f}, on expert states "
                           f"{m['agreement_expert_states']:.3f}"])
