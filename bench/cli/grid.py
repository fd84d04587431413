"""``roadmimic run``, ``leaderboard build``, ``submit`` and ``verify``: a suite's grid of runs,
the boards made from them, submissions, and re-running a board's runs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from roadmimic.bench.cli.common import (
    Output,
    UsageError,
    command,
    executor_options,
    group,
    json_option,
    limits,
    limits_options,
    methods_option,
    out_option,
    progress,
    seed_option,
    suite_option,
    whole,
    write,
)
from roadmimic.core.userinput import Problem


def add_parsers(top: Any) -> None:
    add_run(top)
    sub = group(top, "leaderboard", help="ranked boards from RunResults")
    add_leaderboard_build(sub)
    add_submit(top)
    add_verify(top)


def add_run(top: Any) -> None:
    p = command(top, "run", cmd_run, torch=True,
                help="the main job: a suite's grid of runs, then its board")
    suite_option(p)
    methods_option(p)
    p.add_argument("--tiers", default=None, metavar="A,B",
                   help="a subset of the suite's budget tiers (the untiered methods always run)")
    p.add_argument("--scenarios", default=None, metavar="A,B",
                   help="a subset of the suite's scenarios")
    executor_options(p)
    out_option(p, metavar="DIR", required=False, help="default out/suites/<suite>")
    p.add_argument("--board", default=None, metavar="DIR", help="default leaderboards/<suite>")
    p.add_argument("--no-board", action="store_true", help="only the runs")
    p.add_argument("--within", type=whole("--within", 1, 10**6), default=None,
                   metavar="MINUTES",
                   help="start only runs expected to end within MINUTES (by the longest "
                        "finished run of their kind, at this machine's pace against it); the "
                        "rest are left for a later run")
    json_option(p)


def _grid_text(summary: dict[str, Any]) -> list[str]:
    again = summary.get("measured_again")
    again = f" ({again} measured again from kept policies)" if again else ""
    return [f"{summary['ran']} runs done{again}, {summary['skipped']} skipped (already finished), "
            f"{len(summary['failed'])} failed, in {summary['wall_seconds']:.0f} s: "
            f"{summary['runs_dir']}"]


def cmd_run(args: argparse.Namespace) -> Output:
    from roadmimic.bench.boards import leaderboard
    from roadmimic.bench.grid import runner
    from roadmimic.bench.grid.specs import plan
    from roadmimic.bench.runs.suites import load_suite

    suite = load_suite(args.suite)
    out = Path(args.out or Path("out") / "suites" / suite.name)
    specs = plan(suite, out, methods=args.methods, seeds=args.seeds, tiers=args.tiers,
                 scenarios=args.scenarios)
    summary = runner.run_grid(suite, specs, out, executor=args.executor, workers=args.workers,
                              address=args.address, log=progress(args),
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
            write(f"failed: {run_id}: {reason}", sys.stderr)
        return Output(summary, text, 1)
    if not args.no_board:
        board = Path(args.board or Path("leaderboards") / suite.name)
        leaderboard.update(suite.name, board, Path(summary["runs_dir"]))
        summary["board"] = str(board)
        text.append(f"board: {board / 'README.md'}")
    return Output(summary, text)


def add_leaderboard_build(sub: Any) -> None:
    p = command(sub, "build", cmd_leaderboard_build,
                help="README.md, results.json, index.html, runs/")
    suite_option(p)
    p.add_argument("--runs", action="append", default=[], metavar="DIR",
                   help="RunResult directories, repeatable (default: the board's runs/ and "
                        "out/suites/<suite>/runs)")
    out_option(p, metavar="DIR", required=False,
               help="default leaderboards/<suite>; replaces only a board")
    p.add_argument("--reps", type=whole("--reps", 1, 100_000), default=2000,
                   help="bootstrap replicates")
    p.add_argument("--scenarios", default=None, metavar="A,B",
                   help="only the runs on these of the suite's scenarios (a suite run in parts: "
                        "the scenarios that are complete)")
    json_option(p)


def cmd_leaderboard_build(args: argparse.Namespace) -> Output:
    from roadmimic.bench.boards import leaderboard
    from roadmimic.bench.grid.specs import subset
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
                 subset(args.scenarios, [sc.name for sc in suite.scenarios], "scenario", suite,
                        "scenarios"))
    results = leaderboard.build(suite.name, dirs, board, reps=args.reps, scenarios=scenarios)
    text = []
    for m in results["order"]:
        p, lo, hi = results["methods"][m]["headline"]
        text.append(f"{results['ranks'][m]:>3}  {m:20} {p:6.2f} [{lo:.2f}, {hi:.2f}]")
    text.append(f"board: {board / 'README.md'} ({len(results['runs'])} runs)")
    return Output({"board": str(board), "ranks": results["ranks"], "order": results["order"]},
                  text)


def add_submit(top: Any) -> None:
    p = command(top, "submit", cmd_submit, torch=True,
                help="validate, check and run a submission; add it to the board")
    p.add_argument("file", metavar="FILE.yaml")
    executor_options(p)
    limits_options(p)
    out_option(p, metavar="DIR", required=False, help="default out/suites/<suite>")
    json_option(p)


def cmd_submit(args: argparse.Namespace) -> Output:
    from roadmimic.bench.grid import submissions

    report = submissions.submit(Path(args.file), out=Path(args.out) if args.out else None,
                                executor=args.executor, workers=args.workers,
                                address=args.address, limits=limits(args), log=progress(args))
    return Output(report, [f"{report['submission']}: rank {report['rank']} on "
                           f"{report['board']}/README.md ({report['ran']} runs, "
                           f"{report['wall_seconds']:.0f} s)"])


def add_verify(top: Any) -> None:
    p = command(top, "verify", cmd_verify, torch=True,
                help="re-run a sample of a board's runs; do they reproduce?")
    p.add_argument("directory", metavar="DIR", help="a board or a runs directory")
    p.add_argument("--sample", type=whole("--sample", 1, 10_000), default=2)
    seed_option(p)
    p.add_argument("--agent", default=None, metavar="MODULE:CLASS",
                   help="the code to re-run submitted agents with (never taken from the files)")
    limits_options(p)
    json_option(p)


def cmd_verify(args: argparse.Namespace) -> Output:
    from roadmimic.bench.grid import submissions

    report = submissions.verify(Path(args.directory), sample=args.sample, seed=args.seed,
                                agent=args.agent, limits=limits(args), log=progress(args))
    return Output(report, [f"{report['reproduced']} of {report['checked']} runs reproduced"],
                  0 if report["reproduced"] == report["checked"] else 1)
