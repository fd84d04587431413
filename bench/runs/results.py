"""RunResults: the JSON file one run leaves (docs/architecture.md#file-formats), its schema, and
the one reader every command uses for it (the grid's resume check, boards, ``verify``).

A RunResult may come from a stranger (a downloaded board, a submission's runs), so each is checked
against ``RUN_RESULT`` before anything reads it: the schema version, the type of every field the
board or ``verify`` reads, names that are plain identifiers, and metrics that are finite numbers —
a metric that is undefined for a run (a power-law fit of J(t) when there are no mistakes) is
``null``, never ``NaN`` or ``Infinity``, which are not JSON and would rank a method by accident.
Every metric and resource lies in the range its definition allows (``METRIC_RANGES``: a rate in
[0, 1], not 1e308), the curves have the shapes the board's plots read, and the spec's settings and
budget are ones a run can be made with (``verify`` makes it again). Fields it does not know are
kept but not read.
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path
from typing import Any

from roadmimic import agents
from roadmimic.agents import settings as method_settings
from roadmimic.agents.api import MAX_WALL_SECONDS
from roadmimic.bench.runs.suites import TRANSFER_PREFIX
from roadmimic.bench.runs.training import BUDGET, MAX_BUDGET, check_spent
from roadmimic.bench.scoring import metrics as realism_metrics
from roadmimic.core import outputs, seeding
from roadmimic.core.userinput import (
    ANY,
    NAME,
    Field,
    InputError,
    Validator,
    join_field,
    name_field,
    read_json,
    to_json,
)

RESULT_SCHEMA = 1
RUN_ID = re.compile(rf"{NAME.pattern}__{NAME.pattern}(__{NAME.pattern})?__s\d{{1,6}}")
MAX_RESULT_BYTES = 20_000_000
# The longest a run's training or evaluation can take: 30 days, past the sandbox's longest
# wall-clock limit (7 days) and past any run MAX_BUDGET's env steps allow on one core.
MAX_SECONDS = MAX_WALL_SECONDS
# Physical limits the metrics' ranges are derived from (not from the figures boards show).
MAX_SPEED = 1000.0  # m/s: past any road vehicle; a speed error cannot exceed it
MAX_DISTANCE = MAX_SPEED * 3600  # m: at MAX_SPEED for the longest horizon (3600 s)
MAX_ACCEL = 1000.0  # m/s^2: two orders past any car's
MAX_STEPS = 10**9  # agent-steps or vehicles in one evaluation: MAX_BUDGET's order
# (bench.scoring.evaluation.split_metrics, docs/metrics.md): every metric a RunResult may hold,
# with the range its definition allows; a metric outside it is refused, since the board would
# rank by it. Rates and shares are fractions; an R^2 of a least-squares fit with intercept lies
# in [0, 1] (a margin for rounding); shift_ratio = (on + 0.01) / (off + 0.01) of two fractions;
# an RBF kernel is in [0, 1], so MMD^2 in [0, 2]; features standardised by an expert spread
# floored at 1e-6 keep an energy distance below 1e10; a realism likelihood is a probability, and
# its meta-metric a likelihood over the expert's own (1 = as likely; smoothing lets it pass 1
# a little, never tenfold); progress is a distance ratio to the expert's, 100x being past any
# top speed over the same steps unless the expert stood still; a power-law exponent past +-100
# would mean growth by 10^100 over a decade of ages.
_RATE = (0.0, 1.0)
_R2 = (-1e-6, 1.0 + 1e-6)
_EXPONENT = (-100.0, 100.0)
METRIC_RANGES: dict[str, tuple[float, float]] = {
    "error_on_policy": _RATE, "error_expert_states": _RATE, "shift_ratio": (0.0, 101.0 + 1e-6),
    "accel_error_on_policy": (0.0, MAX_ACCEL), "accel_error_expert_states": (0.0, MAX_ACCEL),
    "lane_error_on_policy": _RATE, "lane_error_expert_states": _RATE,
    "steer_error_on_policy": (0.0, 2 * math.pi), "steer_error_expert_states": (0.0, 2 * math.pi),
    "agreement_on_policy": _RATE, "agreement_expert_states": _RATE,
    "rmse_beta": _EXPONENT, "rmse_beta_r2": _R2, "mistakes_alpha": _EXPONENT,
    "mistakes_alpha_r2": _R2, "mistakes_per_vehicle": (0.0, MAX_STEPS),
    "c2st_auc": _RATE, "mmd2": (0.0, 2.0), "energy_distance": (0.0, 1e10),
    "realism_meta": (0.0, 10.0), "realism_meta_raw": _RATE,
    "collision_rate": _RATE, "off_road_rate": _RATE, "hard_brake_rate": _RATE,
    "lane_change_rate": _RATE, "progress": (-100.0, 100.0), "mean_return": (-1e9, 1e9),
    "expert_collision_rate": _RATE, "expert_hard_brake_rate": _RATE,
    "expert_lane_change_rate": _RATE, "agent_steps": (0, MAX_STEPS),
    "expert_agent_steps": (0, MAX_STEPS), "vehicles": (0, MAX_STEPS),
}
# metrics named by a horizon or a feature: position_rmse_8s, realism_speed
METRIC_PATTERNS: tuple[tuple[re.Pattern, tuple[float, float]], ...] = (
    (re.compile(r"position_rmse_\d+(\.\d+)?s"), (0.0, MAX_DISTANCE)),
    (re.compile(r"speed_rmse_\d+(\.\d+)?s"), (0.0, MAX_SPEED)),
    (re.compile(r"realism_[a-z_]+"), _RATE),
)


def metric_range(name: str) -> tuple[float, float] | None:
    """The range metric ``name`` may take (``METRIC_RANGES``), or None for no such metric."""
    if name in METRIC_RANGES:
        return METRIC_RANGES[name]
    return next((r for pattern, r in METRIC_PATTERNS if pattern.fullmatch(name)), None)


_NUMBER = Field((int, float), "a finite number, or null when undefined")
_COUNT = Field(int, min=0, max=2**62)
_SECONDS = Field((int, float), "seconds", min=0, max=MAX_SECONDS)
_USED = Field(int, "resource used", min=0, max=MAX_BUDGET)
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

# the spec a run was made from (bench.grid.specs.RunSpec)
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
    "wall_seconds": _SECONDS,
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
    "resources": Field(dict, "resources used", required=True, schema={
        "demo_transitions": _USED, "env_steps": _USED, "expert_queries": _USED,
        "wall_seconds": _SECONDS, "train_seconds": _SECONDS, "eval_seconds": _SECONDS}),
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
    for key, split in data["splits"].items():
        _check_split(split, spec, join_field("splits", key), v)
    if agent in agents.METHODS:  # what verify trains with: checked before any run starts
        method = agents.METHODS[agent]
        method_settings.check(method.Config, spec["settings"], v, "spec.settings")
        try:
            check_spent(method, spec["budget"], "spec.budget")
        except InputError as err:
            v.problems += InputError.of(err, where=where).entries
    v.raise_problems(ResultError)
    for split in data["splits"].values():
        metrics = split["metrics"]
        for key, value in metrics.items():
            if value is None:
                metrics[key] = math.nan
    return data


@functools.cache
def _realism_features() -> dict[str, realism_metrics.FeatureBins]:
    return dict(realism_metrics.load_realism_config().features)


def _check_split(split: dict[str, Any], spec: dict[str, Any], at: str, v: Validator) -> None:
    """A split's metrics inside their ranges (``metric_range``) and curves of the shapes the
    board's plots read: one RMSE per horizon of the spec, J(t) at every t, and every realism
    histogram of the bins ``bench/scoring/realism.yaml`` gives its feature."""
    for name, value in split["metrics"].items():
        where = join_field(at, f"metrics.{name}")
        bounds = metric_range(name)
        if bounds is None:
            v.problem(where, "not a metric (docs/metrics.md)")
        elif value is not None and not bounds[0] <= value <= bounds[1]:
            v.problem(where, f"must be in [{bounds[0]:g}, {bounds[1]:g}], got {value:g}")
    curves = split["curves"]
    horizons = curves.get("horizons_s")
    if horizons is not None and [float(h) for h in horizons] != [float(h) for h in
                                                                  spec["horizons"]]:
        v.problem(join_field(at, "curves.horizons_s"), "differs from spec.horizons")
    for name in ("position_rmse", "speed_rmse"):
        values = curves.get(name)
        if values is not None and len(values) != len(spec["horizons"]):
            v.problem(join_field(at, f"curves.{name}"), f"has {len(values)} values for "
                                                         f"{len(spec['horizons'])} horizons")
    mistakes = curves.get("mistakes_so_far") or {}
    if len(mistakes.get("t") or []) != len(mistakes.get("j") or []):
        v.problem(join_field(at, "curves.mistakes_so_far"), "needs one j per t")
    features = _realism_features()
    for name, hist in (curves.get("realism_histograms") or {}).items():
        where = join_field(at, f"curves.realism_histograms.{name}")
        if name not in features:
            v.problem(where, f"not a realism feature ({', '.join(features)})")
            continue
        if hist.get("range") is not None and list(hist["range"]) != [features[name].lo,
                                                                      features[name].hi]:
            v.problem(join_field(where, "range"), "differs from bench/scoring/realism.yaml's")
        counts = hist.get("counts")
        if counts is not None and len(counts) != features[name].bins:
            v.problem(join_field(where, "counts"), f"has {len(counts)} bins, "
                                                   f"not {features[name].bins}")


def load_run(path: Path) -> dict[str, Any]:
    """The RunResult in ``path``, checked (``check_run``)."""
    return check_run(read_json(path, error=ResultError, max_bytes=MAX_RESULT_BYTES), str(path))


def write_run(path: Path, data: dict[str, Any]) -> None:
    """Write a RunResult atomically (undefined metrics as ``null``)."""
    outputs.write_text(Path(path), to_json(data))
