"""``roadmimic scenarios list|validate|show|preview|learnability``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from roadmimic import envs
from roadmimic.bench.cli.common import (
    MAX_EPISODES,
    Output,
    UsageError,
    agent_option,
    command,
    episodes_option,
    given_as,
    group,
    json_option,
    out_option,
    progress,
    scenario_option,
    seed_option,
    split_of,
    whole,
    whole_list,
    write,
)
from roadmimic.core.userinput import Problem
from roadmimic.envs import backends
from roadmimic.envs.scenario import ScenarioError


def add_parsers(top: Any) -> None:
    sub = group(top, "scenarios", help="list, validate, show and preview scenarios")
    for add in (add_list, add_validate, add_show, add_preview, add_learnability):
        add(sub)


def add_list(sub: Any) -> None:
    p = command(sub, "list", cmd_list, help="the default suite")
    json_option(p)


def cmd_list(args: argparse.Namespace) -> Output:
    rows = [{"name": s.name, "backend": s.backend, "splits": list(s.splits),
             "action": s.action_mode, "max_agents": s.max_agents, "file": str(s.file),
             "hash": s.hash, "description": s.description} for s in envs.iter_scenarios()]
    text = [f"{'name':<14}{'backend':<9}{'action':<13}{'agents':>6}  splits"]
    text += [f"{r['name']:<14}{r['backend']:<9}{r['action']:<13}{r['max_agents']:>6}  "
             f"{', '.join(r['splits'])}" for r in rows]
    return Output(rows, text)


def add_validate(sub: Any) -> None:
    p = command(sub, "validate", cmd_validate,
                help="check scenario files; exit 2 naming every problem")
    p.add_argument("files", nargs="+", metavar="FILE")
    json_option(p)


def cmd_validate(args: argparse.Namespace) -> Output:
    problems: list[Problem] = []
    rows = []
    for file in args.files:
        try:
            scenario = envs.load_scenario(file)  # as typed: ./ring is a path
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
                write(f"{file}: ok ({scenario.name}, {scenario.backend}, splits "
                      f"{', '.join(scenario.splits)}, hash {scenario.hash}){note}", sys.stdout)
    if problems:
        raise ScenarioError(problems)
    return Output(rows, [])


def add_show(sub: Any) -> None:
    p = command(sub, "show", cmd_show, help="print the resolved configuration of a split")
    scenario_option(p)
    json_option(p)


def cmd_show(args: argparse.Namespace) -> Output:
    import yaml

    scenario = envs.load_scenario(args.name)
    cfg = envs.scenario.applicable(scenario.config(split_of(scenario, args.split)))
    cfg["hash"] = scenario.hash
    return Output(cfg, [yaml.safe_dump(cfg, sort_keys=False).rstrip("\n")])


def add_preview(sub: Any) -> None:
    p = command(sub, "preview", cmd_preview,
                help="render a short rollout (the expert, or --policy) to a GIF")
    scenario_option(p)
    out_option(p, metavar="FILE.gif")
    p.add_argument("--policy", default=None, metavar="POLICY_DIR",
                   help="a trained policy drives the agents instead of the expert")
    p.add_argument("--agent", default=None, metavar="MODULE:CLASS",
                   help="the code of a --policy of your own agent (never taken from the files)")
    p.add_argument("--steps", type=whole("--steps", 1, 10_000), default=40, help="policy steps")
    seed_option(p)
    json_option(p)


def cmd_preview(args: argparse.Namespace) -> Output:
    from roadmimic.bench.harness.preview import PreviewError, preview
    from roadmimic.bench.runs import training

    scenario = envs.load_scenario(args.name)
    if Path(args.out).suffix.lower() != ".gif":
        raise UsageError(Problem(f"expected a .gif file name, got {args.out}", where="--out"))
    split = split_of(scenario, args.split)
    policy = None
    if args.policy is not None:
        policy = training.load_policy(Path(args.policy), agent_option(args.agent))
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


def add_learnability(sub: Any) -> None:
    # small networks: more threads than one only oversubscribe the cores (``torch``)
    p = command(sub, "learnability", cmd_learnability, torch=True,
                help="how well BC and k-NN copy the expert from its observation, as the data "
                     "grows")
    scenario_option(p)
    p.add_argument("--episodes", type=whole_list("--episodes", 1, MAX_EPISODES),
                   default=[10, 40, 160], metavar="N,N,...",
                   help="demonstration episodes per size (default 10,40,160)")
    episodes_option(p, name="--held-out", default=20)
    p.add_argument("--options", default=None, metavar="A,B",
                   help="opt-in observation blocks to switch on: "
                        + ", ".join(f"{o} ({' or '.join(only)})" if only else o
                                    for o, only in backends.option_backends().items()))
    seed_option(p)
    json_option(p)


def cmd_learnability(args: argparse.Namespace) -> Output:
    """Ceilings of BC and k-nearest neighbours on held-out expert states (bench/learnability)."""
    from roadmimic.bench.harness import learnability

    scenario = envs.load_scenario(args.name)
    split = split_of(scenario, args.split)
    options = [o.strip() for o in args.options.split(",") if o.strip()] if args.options else []
    if options:  # a bad name is refused by the scenario schema, naming the field
        with given_as("--options"):
            envs.load_scenario(args.name, observation={o: True for o in options})
    report = learnability.learnability(args.name, episodes=args.episodes,
                                       held_out=args.held_out, seed=args.seed, split=split,
                                       options=options, progress=progress(args))
    return Output(report, learnability.render(report).rstrip("\n").split("\n"))
