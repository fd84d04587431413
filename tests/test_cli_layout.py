"""The CLI package and the grid's plan: the slice of a suite a command line asks for is the
library's (``bench.grid.specs.plan``), its refusals name the parameter; each command says
itself whether it loads torch; building the parser loads neither torch nor the sandbox, and the
sandbox limits' defaults are still the sandbox's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from roadmimic.bench.cli import build_parser
from roadmimic.bench.grid.specs import plan
from roadmimic.bench.runs.suites import load_suite
from roadmimic.core.userinput import InputError

ROOT = Path(__file__).resolve().parent.parent


def test_plan_slices_the_suite_as_filtering_its_whole_plan_would(tmp_path):
    """``run --methods/--scenarios/--tiers/--seeds``: the untiered methods run whatever the
    tiers, the order stays scenario-major."""
    standard = load_suite("standard")
    whole = plan(standard, tmp_path)
    sliced = plan(standard, tmp_path, methods="bc, dagger", scenarios=["merge", "ring"],
                  tiers="1e6", seeds=2)
    wanted = [s for s in whole if s.method in ("bc", "dagger") and s.scenario in ("merge", "ring")
              and s.tier in (None, "1e6") and s.seed < 2]
    assert sliced == wanted
    assert {(s.method, s.tier) for s in sliced} == {("bc", None), ("dagger", "1e6")}
    assert [s.scenario for s in sliced] == ["merge"] * 4 + ["ring"] * 4


@pytest.mark.parametrize("slice_, field, wording", [
    ({"tiers": "1e9"}, "tiers", "'1e9' is not a tier of suite quick (has: 1e5)"),
    ({"scenarios": "ring,moon"}, "scenarios", "'moon' is not a scenario of suite quick"),
    ({"methods": " , "}, "methods", "' , ' is not a method of suite quick"),
    ({"methods": ["bc", "wizard"]}, "methods", "'wizard' is not a method of suite quick"),
])
def test_plan_refuses_a_slice_the_suite_does_not_have_naming_the_parameter(tmp_path, slice_,
                                                                          field, wording):
    with pytest.raises(InputError) as err:
        plan(load_suite("quick"), tmp_path, **slice_)
    problem = err.value.entries[0]
    assert problem.field == field and not problem.where and problem.what.startswith(wording)


def test_a_submitted_agent_is_a_method_of_the_plan_it_is_given_for(tmp_path):
    specs = plan(load_suite("smoke"), tmp_path, methods=["mine"], agent_for={"mine": "m:C"})
    assert specs and {(s.method, s.agent) for s in specs} == {("mine", "m:C")}


@pytest.mark.parametrize("argv, torch", [
    (["scenarios", "list"], False), (["demos", "check", "d"], False),
    (["methods", "list"], False), (["leaderboard", "build", "--suite", "smoke"], False),
    (["scenarios", "learnability", "ring"], True),
    (["train", "bc", "ring", "--demos", "d", "--out", "o", "--seed", "0"], True),
    (["evaluate", "p", "ring", "--episodes", "1", "--seed", "0", "--out", "o.json"], True),
    (["run", "--suite", "smoke"], True), (["submit", "s.yaml"], True), (["verify", "d"], True),
    (["perf", "identity"], True), (["perf", "grid"], True),
])
def test_each_command_says_whether_it_loads_torch(argv, torch):
    assert build_parser().parse_args(argv).torch is torch


_BUILD = """
import sys
from roadmimic.bench.cli import build_parser
parser = build_parser()
loaded = [m for m in ("torch", "roadmimic.bench.grid.sandbox") if m in sys.modules]
assert not loaded, loaded
args = parser.parse_args(["verify", "d"])
from roadmimic.bench.grid.sandbox import DEFAULT_LIMITS
assert args.time_limit == DEFAULT_LIMITS.seconds, args.time_limit
assert args.memory_limit == DEFAULT_LIMITS.memory / 2**30, args.memory_limit
assert parser.parse_args(["verify", "d", "--time-limit", "5"]).time_limit == 5.0
print(parser._subparsers._group_actions[0].choices["submit"].format_help())
"""


def test_building_the_parser_loads_no_torch_and_the_limits_default_to_the_sandboxs():
    done = subprocess.run([sys.executable, "-c", _BUILD], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    from roadmimic.bench.grid.sandbox import DEFAULT_LIMITS

    help_text = " ".join(done.stdout.split())
    assert f"wall clock per sandboxed job (default {DEFAULT_LIMITS.seconds:g})" in help_text
    assert f"memory per sandboxed job (default {DEFAULT_LIMITS.memory / 2**30:g} GiB)" in help_text
