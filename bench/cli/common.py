"""What every command of the CLI shares: registration, the options several commands take,
printing, and the wording of errors.

Library code raises ``core.userinput.InputError`` naming fields and parameters (``out``,
``settings.hidden``); only the CLI words them as options (``OPTIONS``: ``--out``, ``--set
hidden``, ``message``). Every command returns an ``Output`` and ``emit`` prints it, as JSON with
``--json`` or as text; progress lines go through ``progress`` (to stderr with ``--json``).
Options shared by several commands are added by the ``*_option`` helpers, so they read and check
the same everywhere. A command is added with ``command``, which records its handler and whether
it loads torch (``main`` then sets torch to one thread first).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
from collections.abc import Callable, Iterator
from typing import Any

from roadmimic import envs
from roadmimic.core.outputs import OutputError
from roadmimic.core.userinput import InputError, Problem, to_json

# library parameter -> the option (or argument) that gives it on the command line
OPTIONS = {
    "out": "--out", "force": "--force", "demos": "--demos", "settings": "--set",
    "budget": "--budget", "split": "--split", "episodes": "--episodes", "seed": "--seed",
    "workers": "--workers", "executor": "--executor", "runs": "--runs", "reps": "--reps",
    "methods": "--methods", "seeds": "--seeds", "agent": "--agent", "board": "--board",
    "scenarios": "--scenarios", "tiers": "--tiers",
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


Handler = Callable[[argparse.Namespace], Output]


def write(text: str, stream: Any) -> None:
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
        write(to_json(out.data, sort_keys=True).rstrip("\n"), sys.stdout)
    elif out.text:
        write("\n".join(out.text), sys.stdout)


def progress(args: argparse.Namespace) -> Callable[[str], None]:
    """Where progress lines go: stdout, or stderr when stdout carries JSON."""
    stream = sys.stderr if getattr(args, "json", False) else sys.stdout
    return lambda line: write(line, stream)


def message(problem: Problem) -> str:
    """A library problem as the command line words it: a parameter as its option."""
    head, _, rest = problem.field.partition(".")
    if not problem.where and head in OPTIONS:
        problem = Problem(problem.what, rest, OPTIONS[head], problem.mentions)
    return problem.render(lambda name: OPTIONS.get(name, name))


@contextlib.contextmanager
def given_as(field: str) -> Iterator[None]:
    """Problems raised in the block are about the values of parameter ``field``."""
    try:
        yield
    except InputError as err:
        raise type(err).of(err, field) from None


def silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush cannot fail again."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        # main prints "roadmimic: error: ": a subcommand's parser names only the subcommand
        command = self.prog.removeprefix("roadmimic").strip()
        raise UsageError(f"{command}: {message}" if command else message)


# --- registering commands ----------------------------------------------------------------------


def group(top: Any, name: str, help: str) -> Any:
    """A command with actions (``roadmimic NAME ACTION``); returns where to add the actions."""
    parser = top.add_parser(name, help=help)
    return parser.add_subparsers(dest="action", required=True, parser_class=Parser)


def command(sub: Any, name: str, handler: Handler, help: str, *,
            torch: bool = False) -> argparse.ArgumentParser:
    """Add command (or action) ``name``, done by ``handler``; ``torch``: it trains, loads or
    measures policies, so ``main`` loads torch and sets it to one thread before it runs."""
    parser = sub.add_parser(name, help=help)
    parser.set_defaults(handler=handler, torch=torch)
    return parser


# --- checked values ----------------------------------------------------------------------------


def whole(name: str, lo: int, hi: int) -> Callable[[str], int]:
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


def number(name: str, lo: float, hi: float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not lo < value <= hi:  # also refuses nan
            raise argparse.ArgumentTypeError(f"{name} must be in ({lo:g}, {hi:g}], got {text}")
        return value
    return parse


def whole_list(name: str, lo: int, hi: int) -> Callable[[str], list[int]]:
    def parse(text: str) -> list[int]:
        one = whole(name, lo, hi)
        try:
            return [one(part) for part in text.split(",")]
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"{name} must be whole numbers in [{lo}, {hi}] "
                                             f"separated by commas, got {text!r}") from None
    return parse


workers_list = whole_list("--workers", 1, MAX_WORKERS)


# --- options shared by several commands ---------------------------------------------------------


def json_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="machine-readable output")


def scenario_option(p: argparse.ArgumentParser, split: bool = True) -> None:
    p.add_argument("name", metavar="NAME", help="scenario name or file")
    if split:
        p.add_argument("--split", default="train")


def seed_option(p: argparse.ArgumentParser, *, required: bool = False, default: int = 0,
                help: str | None = None) -> None:
    p.add_argument("--seed", type=whole("--seed", 0, 2**31 - 1), required=required,
                   default=None if required else default, help=help)


def episodes_option(p: argparse.ArgumentParser, *, required: bool = False,
                    default: int | None = None, name: str = "--episodes") -> None:
    p.add_argument(name, type=whole(name, 1, MAX_EPISODES), required=required, default=default)


def out_option(p: argparse.ArgumentParser, *, metavar: str, required: bool = True,
               help: str | None = None) -> None:
    p.add_argument("--out", required=required, default=None, metavar=metavar, help=help)


def force_option(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--force", action="store_true",
                   help=f"replace an existing {what} (never anything else)")


def suite_option(p: argparse.ArgumentParser, default: str | None = None) -> None:
    p.add_argument("--suite", required=default is None, default=default,
                   help="smoke, quick, standard or a suite file")


def methods_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", default=None, metavar="A,B", help="a subset of the suite's")
    p.add_argument("--seeds", type=whole("--seeds", 1, 100), default=None,
                   help="seeds per (scenario, method) (default: the suite's)")


def executor_options(p: argparse.ArgumentParser, workers: bool = True) -> None:
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    if workers:
        p.add_argument("--workers", type=whole("--workers", 1, MAX_WORKERS), default=1,
                       help="runs at once (local processes, or CPUs of a local Ray cluster)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address for ray.init (default: start a local cluster)")


class _SandboxLimit(argparse.Action):
    """An option whose default and help come from the sandbox's ``DEFAULT_LIMITS``, read only
    when its command's parser is used: importing the sandbox loads the training code (and
    torch), which building the parser for ``roadmimic scenarios list`` must not wait for."""

    def __init__(self, option_strings: list[str], dest: str, *,
                 read: Callable[[Any], tuple[float, str]], **kwargs: Any) -> None:
        self._read = read  # DEFAULT_LIMITS -> (default, help)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        setattr(namespace, self.dest, values)

    def _defaults(self) -> tuple[float, str]:
        from roadmimic.bench.grid.sandbox import DEFAULT_LIMITS

        return self._read(DEFAULT_LIMITS)

    # argparse assigns both in __init__; what it assigns (None) is not the sandbox's
    default = property(lambda self: self._defaults()[0], lambda self, value: None)
    help = property(lambda self: self._defaults()[1], lambda self, value: None)


def limits_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--time-limit", type=number("--time-limit", 0, 7 * 24 * 3600),
                   metavar="SECONDS", action=_SandboxLimit, read=lambda d: (
                       d.seconds, f"wall clock per sandboxed job (default {d.seconds:g})"))
    p.add_argument("--memory-limit", type=number("--memory-limit", 0.25, 16_384),
                   metavar="GIB", action=_SandboxLimit, read=lambda d: (
                       d.memory / 2**30,
                       f"memory per sandboxed job (default {d.memory / 2**30:g} GiB)"))


def limits(args: argparse.Namespace) -> Any:
    from roadmimic.bench.grid.sandbox import Limits

    return Limits(seconds=args.time_limit, memory=int(args.memory_limit * 2**30))


def agent_option(spec: str | None) -> Any:
    """``--agent module:Class``: the class of a policy of the user's own agent, or None."""
    from roadmimic import agents

    if spec is None:
        return None
    if not agents.is_entry_point(spec):
        raise UsageError(Problem(f"expected your agent as module:Class, got {spec!r}",
                                 where="--agent"))
    with given_as("agent"):
        return agents.resolve_method(spec)


# --- checks against a scenario ------------------------------------------------------------------


def split_of(scenario: envs.Scenario, split: str) -> str:
    if split not in scenario.splits:
        raise UsageError(Problem(f"scenario {scenario.name} has no split {split!r} "
                                 f"(have {', '.join(scenario.splits)})", where="--split"))
    return split


def engine(scenario: envs.Scenario, engine: str | None) -> dict[str, str]:
    """``--engine`` as a scenario override; refused on scenarios that have one engine only."""
    if engine is None:
        return {}
    highway_only(scenario, "--engine")
    return {"engine": engine}


def highway_only(scenario: envs.Scenario, option: str) -> None:
    if scenario.backend != "highway":
        raise UsageError(Problem(f"scenario {scenario.name} runs on {scenario.backend}; only "
                                 "highway-env scenarios have a fast and a stock engine",
                                 where=option))
