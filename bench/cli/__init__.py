"""The roadmimic command line.

Exit codes: 0 success; 2 bad input (a file, a directory, an argument, an output that must not be
replaced), one line per problem on stderr naming the option, or the file and field, and no
traceback; 1 a check that did not pass (``run`` with failed runs, ``verify``, ``perf identity``)
or a bug (with its traceback).

Each command lives in the module of its group, its options beside its handler: ``scenarios``,
``demos``, ``methods`` (``methods``, ``train``, ``evaluate``), ``grid`` (``run``,
``leaderboard``, ``submit``, ``verify``) and ``perf``; ``common`` holds what they share (see
there: registration, shared options, printing, the wording of errors as options).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from roadmimic.bench.cli import demos, grid, methods, perf, scenarios
from roadmimic.bench.cli.common import Parser, emit, message, silence_stdout
from roadmimic.core.userinput import InputError


def build_parser() -> argparse.ArgumentParser:
    """Every command, in the order ``roadmimic --help`` lists them."""
    parser = Parser(prog="roadmimic", description=__doc__.splitlines()[0])
    top = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for group in (scenarios, demos, methods, grid, perf):
        group.add_parsers(top)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.torch:
            import torch

            # the networks are small: extra threads only add overhead, and on a shared
            # machine they oversubscribe the cores
            torch.set_num_threads(1)
        out = args.handler(args)
        emit(out, getattr(args, "json", False))
        return out.code
    except InputError as exc:
        for problem in exc.entries:
            print(f"roadmimic: error: {message(problem)}", file=sys.stderr)
        if exc.entries and exc.entries[0].where == "<stdout>":
            silence_stdout()
        return 2
    except KeyboardInterrupt:
        print("roadmimic: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        silence_stdout()
        return 0
