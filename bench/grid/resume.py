"""The resume rules: which runs an output directory already holds. A run is ``finished`` when
its RunResult was trained as the run trains today and measured by today's evaluation; a
RunResult that only an older evaluation measured keeps its training (``kept_training``) while
the policy that training wrote is still there; a dataset is reused while ``current_demos``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from roadmimic import agents, envs
from roadmimic.bench.grid.specs import RunSpec, sandboxed
from roadmimic.bench.runs import results, training
from roadmimic.bench.runs.suites import Suite
from roadmimic.bench.scoring import evaluation
from roadmimic.core import numerics
from roadmimic.core.userinput import InputError, read_json
from roadmimic.data import datasets

# where a run kept its files: a result moved to another output directory (runs of a suite run
# in parts, gathered from several) is the same run
LOCATION_FIELDS = ("demos", "policy_dir")


def finished(path: Path, spec: RunSpec, scenario: envs.Scenario,
             transfers: dict[str, envs.Scenario] | None = None) -> bool:
    """A complete result for this run (atomic writes mean a file is whole or absent), trained
    as this run trains (``_trained_as``) and measured by this evaluation."""
    data = _result(path)
    return (data is not None and _trained_as(data, spec, scenario, transfers or {})
            and data.get("evaluation_version", 1) == evaluation.VERSION)


def kept_training(path: Path, spec: RunSpec, scenario: envs.Scenario,
                  transfers: dict[str, envs.Scenario] | None = None) -> dict[str, Any] | None:
    """The RunResult at ``path`` when only an older evaluation measured it and the policy its
    training wrote is still in the run's policy directory: the run is then measured again from
    that policy (``run_one``'s ``kept``) instead of trained again, since the same training
    makes the same policy. The policy's ``config.json`` must name the RunResult's method, seed
    and configuration, and be no newer than the RunResult (a later training of the run, cut off
    before it wrote its RunResult, is not that run's). A submitted agent's runs are never kept
    (its code runs only in the sandbox)."""
    data = _result(path)
    if (data is None or sandboxed(spec) or data.get("evaluation_version", 1) == evaluation.VERSION
            or not _trained_as(data, spec, scenario, transfers or {})):
        return None
    config_file = Path(spec.policy_dir) / agents.CONFIG_FILE
    try:
        saved = read_json(config_file)
        newest = max(f.stat().st_mtime for f in Path(spec.policy_dir).iterdir())
        if newest > path.stat().st_mtime:
            return None
    except (InputError, OSError, ValueError):  # no policy there, or not one that reads
        return None
    same = (isinstance(saved, dict) and saved.get("method") == spec.agent
            and saved.get("seed") == spec.seed and saved.get("config") == data.get("config"))
    return data if same else None


def _result(path: Path) -> dict[str, Any] | None:
    try:
        return results.load_run(path)
    except InputError:
        return None


def _trained_as(data: dict[str, Any], spec: RunSpec, scenario: envs.Scenario,
                transfers: dict[str, envs.Scenario]) -> bool:
    """Was ``data`` made by this run's training? Not if from another spec (other settings, seeds
    or budget, not ``LOCATION_FIELDS``), of another version of the scenario or of a transfer
    split's scenario (``transfers``: split -> the scenario it drives), of another version or
    other defaults of a built-in method, or made on another numeric platform
    (``core.numerics``: its kernels round otherwise)."""
    def what(spec_data: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in spec_data.items() if k not in LOCATION_FIELDS}

    return (what(data["spec"]) == what(json.loads(json.dumps(dataclasses.asdict(spec))))
            and data["scenario"]["hash"] == scenario.hash
            and all(data["splits"].get(split, {}).get("scenario_hash") == sc.hash
                    for split, sc in transfers.items())
            and data["provenance"].get("numerics") == numerics.platform()
            and _same_method(data, spec))


def _same_method(data: dict[str, Any], spec: RunSpec) -> bool:
    """Is a built-in method today what made ``data``: the same ``Agent.version``, and its config
    equal on every key both have? A key added since, at a default that keeps what came before,
    is no difference (a default that does not comes with a new version). A submitted agent is
    not read here (its code runs only in the sandbox)."""
    if spec.agent not in agents.METHODS:
        return True
    method = agents.METHODS[spec.agent]
    try:
        today = json.loads(json.dumps(dataclasses.asdict(
            training.method_settings(method, dict(spec.settings)))))
    except InputError:  # a setting the method no longer has: the run cannot be this one
        return False
    recorded = data.get("config") or {}
    return (data.get("method_version", 1) == method.version
            and all(recorded[k] == v for k, v in today.items() if k in recorded))


def current_demos(path: Path, scenario_hash: str, suite: Suite) -> bool:
    """A whole dataset at ``path`` made from this version of its scenario, with the suite's
    demonstration episodes and seed."""
    try:
        meta = datasets.check(path)
    except datasets.DatasetError:
        return False
    return (meta["scenario"]["hash"] == scenario_hash and meta["seed"] == suite.demo_seed
            and meta["counts"]["episodes"] == suite.demo_episodes)
