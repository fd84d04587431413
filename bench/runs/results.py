"""RunResults: the JSON file one run leaves (docs/architecture.md#file-formats), its schema, and
the one reader every command uses for it (the grid's resume check, boards, ``verify``).

A RunResult may come from a stranger (a downloaded board, a submission's runs), so each is checked
against ``RUN_RESULT`` before anything reads it: the schema version, the type of every field the
board or ``verify`` reads, names that are plain identifiers, and metrics that are finite numbers —
a metric that is undefined for a run (a power-law fit of J(t) when there are no mistakes) is
``null``, never ``NaN`` or ``Infinity``, which are not JSON and would rank a method by accident.
Fields it does not know are kept but not read.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from roadmimic import agents
from roadmimic.bench.runs.suites import TRANSFER_PREFIX
from roadmimic.bench.runs.training import BUDGET
from roadmimic.core import outputs, seeding
from roadmimic.core.userinput import (
    ANY,
    NAME,
    Field,
    InputError,
    Validator,
    name_field,
    read_json,
    to_json,
)

RESULT_SCHEMA = 1
RUN_ID = re.compile(rf"{NAME.pattern}__{NAME.pattern}(__{NAME.pattern})?__s\d{{1,6}}")
MAX_RESULT_BYTES = 20_000_000

_NUMBER = Field((int, float), "a finite number, or null when undefined")
_COUNT = Field(int, min=0, max=2**62)
_SEED = Field(int, "a seed", min=0, max=seeding.SEED_LIMIT)
_HORIZONS = Field(list, "horizons [s]", min_items=1, max_items=32,
                  items=Field((int, float), required=True, above=0, max=3600))
# a split of the run's scenario, or another scenario's split a policy is moved to
# (bench.runs.suites)
_SPLIT_KEY = Field(str, "split", required=True, pattern=re.compile(
    rf"({re.escape(TRANSFER_PREFIX)})?{NAME.pattern}(/{NAME.pattern})?"),
    rule="a split name, or transfer:scenario[/split]")
_HEX16 = Field(str, pattern=re.compile(r"[0-9a-f]{16}"), rule="16 hexadecimal digits")
_HEX64 = Field(str, pattern=re.compile(r"[0-9a-f]{64}"), rule="64 hexadecimal digits")

# the spec a run was made from (bench.grid.runner.RunSpec)
RUN_SPEC: dict[str, Field] = {
    "suite": name_field("suite", required=True),
    "scenario": name_field("scenario", required=True),
    "method": name_field("the name on the board", required=True),
    "agent": Field(str, "a built-in method or an entry point module:Class", required=True,
                   max_length=300),
    "settings": Field(dict, "method settings", required=True),
    "seed": Field(int, "run seed", required=True, min=0, max=10**6),
    "splits": Field(list, "splits", required=True, min_items=1, max_items=32, unique=True,
                    items=_SPLIT_KEY),
    "eval_seeds": Field(dict, "evaluation seed per split", required=True, keys=_SPLIT_KEY,
                        values=_SEED),
    "transfers": Field(dict, "transfer split -> [target scenario, target split]",
                       keys=_SPLIT_KEY, values=Field(list, length=2, items=name_field(
                           "scenario or split", required=True))),
    "eval_episodes": Field(int, "evaluation episodes", required=True, min=1, max=10_000),
    "horizons": Field(list, "horizons [s]", required=True, min_items=1, max_items=32,
                      items=Field((int, float), required=True, above=0, max=3600)),
    "budget": Field(dict, "budget", required=True, schema=BUDGET),
    "demos": Field(str, "demonstrations directory", required=True, max_length=4096),
    "demo_episodes": Field(int, "demonstration episodes", required=True, min=1, max=10_000),
    "demo_seed": Field(int, "dataset seed", required=True, min=0, max=seeding.SEED_LIMIT),
    "policy_dir": Field(str, "policy directory", required=True, max_length=4096),
    "submission": name_field("submission name"),
    "tier": name_field("budget tier"),
}

_SPLIT_RESULT: dict[str, Field] = {
    "split": name_field("split", required=True),
    "scenario": name_field("the scenario evaluated on, when another (a transfer split)"),
    "scenario_hash": _HEX16,  # that scenario's version: a transfer is stale when it changes
    "seed": _SEED,
    "episodes": Field(int, "episodes", required=True, min=1, max=10_000),
    "metrics": Field(dict, "metrics", required=True, keys=Field(str, max_length=100),
                     values=_NUMBER),
    "curves": Field(dict, "curves for the board's plots", required=True, others=Field(ANY),
                    schema={
                        "horizons_s": _HORIZONS,
                        "position_rmse": Field(list, items=_NUMBER, max_items=32),
                        "speed_rmse": Field(list, items=_NUMBER, max_items=32),
                        "mistakes_so_far": Field(dict, schema={
                            "t": Field(list, items=_NUMBER, max_items=10_000),
                            "j": Field(list, items=_NUMBER, max_items=10_000)}),
                        "realism_histograms": Field(dict, keys=Field(str, max_length=100),
                                                    values=Field(dict, schema={
                                                        "range": Field(list, length=2,
                                                                       items=_NUMBER),
                                                        "counts": Field(list, items=_COUNT,
                                                                        max_items=10_000)}))}),
    "wall_seconds": Field((int, float), min=0),
}

RUN_RESULT: dict[str, Field] = {
    "schema_version": Field(int, "format version", required=True, choices=(RESULT_SCHEMA,)),
    "run_id": Field(str, "scenario__method[__tier]__sSEED", required=True, pattern=RUN_ID,
                    rule="scenario__method[__tier]__sSEED"),
    "suite": name_field("suite", required=True),
    "scenario": Field(dict, "scenario", required=True, schema={
        "name": name_field("scenario", required=True), "hash": _HEX16}),
    "method": name_field("the name on the board", required=True),
    "agent": Field(str, max_length=300),
    "config": Field(dict, "the method's configuration"),
    "method_version": Field(int, "the built-in method's version (1 when absent)", min=1,
                            max=10**6),
    "evaluation_version": Field(int, "the evaluation's version (1 when absent)", min=1,
                                max=10**6),
    "seed": Field(int, "run seed", required=True, min=0, max=10**6),
    "budget": Field(dict, "budget", schema=BUDGET),
    "submission": name_field("submission name"),
    "resources": Field(dict, "resources used", required=True, keys=Field(str, max_length=100),
                       values=Field((int, float), min=0)),
    "splits": Field(dict, "results per split", required=True, keys=_SPLIT_KEY,
                    values=Field(dict, required=True, schema=_SPLIT_RESULT, others=Field(ANY))),
    "spec": Field(dict, "the run's spec", required=True, schema=RUN_SPEC),
    "provenance": Field(dict, "provenance", required=True, others=Field(ANY), schema={
        "git_commit": Field(str, max_length=100), "git_dirty": Field(bool),
        "packages": Field(dict, values=Field(str, max_length=200)),
        "python": Field(str, max_length=100),
        "dataset_sha256": Field(dict, keys=Field(str, max_length=200), values=_HEX64),
        "dataset_seeds": Field(dict, schema={"seed": _SEED, "episode_seeds": Field(
            list, items=_SEED, max_items=10**6)})}),
}


def run_id(scenario: str, method: str, seed: int, tier: str | None = None) -> str:
    """A run's id, its RunResult's file name: ``scenario__method[__tier]__sSEED``."""
    return f"{scenario}__{method}__{tier + '__' if tier else ''}s{seed}"


class ResultError(InputError):
    """A RunResult that cannot be used; names the file and the field."""


def check_run(data: Any, where: str) -> dict[str, Any]:
    """``data`` checked against ``RUN_RESULT`` and for the consistency the board relies on; its
    undefined (``null``) metrics as ``NaN`` in memory, where the arithmetic skips them."""
    v = Validator(where)
    v.mapping(data, RUN_RESULT, others=Field(ANY))
    v.raise_problems(ResultError)
    spec = data["spec"]
    agent = spec["agent"]
    if agent not in agents.METHODS and not agents.is_entry_point(agent):
        v.problem("spec.agent", f"{agent!r} is neither a method nor an entry point module:Class")
    if "train" not in data["splits"]:
        v.problem("splits.train", "missing")
    expected = run_id(data["scenario"]["name"], data["method"], data["seed"], spec.get("tier"))
    if data["run_id"] != expected:
        v.problem("run_id", f"{data['run_id']!r} does not match its scenario, method and seed "
                            f"({expected!r})")
    for key in ("suite", "scenario", "method", "seed"):
        recorded = data[key]["name"] if key == "scenario" else data[key]
        if spec[key] != recorded:
            v.problem(f"spec.{key}", f"{spec[key]!r} differs from {key} {recorded!r}")
    if sorted(spec["eval_seeds"]) != sorted(spec["splits"]):
        v.problem("spec.eval_seeds", "needs one seed per split of spec.splits")
    v.raise_problems(ResultError)
    for split in data["splits"].values():
        metrics = split["metrics"]
        for key, value in metrics.items():
            if value is None:
                metrics[key] = math.nan
    return data


def load_run(path: Path) -> dict[str, Any]:
    """The RunResult in ``path``, checked (``check_run``)."""
    return check_run(read_json(path, error=ResultError, max_bytes=MAX_RESULT_BYTES), str(path))


def write_run(path: Path, data: dict[str, Any]) -> None:
    """Write a RunResult atomically (undefined metrics as ``null``)."""
    outputs.write_text(Path(path), to_json(data))
