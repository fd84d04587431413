"""One run of a grid, in whichever process runs it: ``run_one`` trains and evaluates a
``RunSpec`` and returns its RunResult (the driver alone writes result files); ``make_demos``
makes a scenario's expert demonstrations the runs learn from. Nothing here knows of the
sandbox: the sandbox calls ``run_one`` for a submitted agent's runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from roadmimic import agents, envs
from roadmimic.bench.grid.provenance import provenance
from roadmimic.bench.grid.specs import RunSpec
from roadmimic.bench.runs import suites, training
from roadmimic.bench.runs.results import RESULT_SCHEMA
from roadmimic.bench.scoring import evaluation
from roadmimic.core.userinput import InputError
from roadmimic.data import datasets


def run_one(spec_data: dict[str, Any], kept: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train and evaluate one run; returns its RunResult (the driver writes it). A submitted
    agent's actions are checked at every step (``agents.testing.CheckedAgent``). With ``kept``,
    the run's earlier RunResult (``kept_training``), its policy is loaded and measured again,
    and the training's resources and commit are that RunResult's."""
    import torch

    from roadmimic.agents.api import Budget
    from roadmimic.agents.testing import CheckedAgent

    torch.set_num_threads(1)  # one core per run: the executor parallelises across runs
    spec = RunSpec.from_dict(spec_data)
    scenario = envs.load_scenario(spec.scenario)
    trained = None
    if kept is not None:
        try:
            trained = training.load_policy(Path(spec.policy_dir))
        except InputError:  # not the policy kept_training read: train it again
            kept = None
    if trained is None:
        trained = training.train(spec.agent, spec.scenario, demos=Path(spec.demos),
                                 out=Path(spec.policy_dir), seed=spec.seed,
                                 settings=spec.settings, budget=Budget(**spec.budget),
                                 force=True)
    agent = CheckedAgent(trained, trained.action_space) if agents.is_entry_point(spec.agent) \
        else trained
    splits = {}
    for split in spec.splits:
        target, target_split = spec.transfers.get(split, (scenario.name, split))
        splits[split] = evaluation.evaluate_policy(
            agent, scenario if target == scenario.name
            else suites.transfer_scenario(scenario, target),
            split=target_split, episodes=spec.eval_episodes, seed=spec.eval_seeds[split],
            horizons=spec.horizons)
        if split in spec.transfers:
            splits[split].update(scenario=target, scenario_hash=suites.transfer_scenario(
                scenario, target).hash)
    if kept is None:
        usage = dataclasses.asdict(trained.usage)
        usage["train_seconds"] = usage["wall_seconds"]
        made = provenance(Path(spec.demos))
    else:
        usage = {k: v for k, v in kept["resources"].items() if k != "eval_seconds"}
        made = {**provenance(Path(spec.demos)), "trained_by": {
            k: kept["provenance"].get(k) for k in ("git_commit", "git_dirty")}}
    return {
        "schema_version": RESULT_SCHEMA, "run_id": spec.run_id, "suite": spec.suite,
        "scenario": {"name": scenario.name, "hash": scenario.hash}, "method": spec.method,
        "agent": spec.agent, "config": dataclasses.asdict(trained.config),
        "method_version": type(trained).version, "evaluation_version": evaluation.VERSION,
        "seed": spec.seed,
        "budget": spec.budget, "submission": spec.submission,
        "resources": {**usage,
                      "eval_seconds": sum(s["wall_seconds"] for s in splits.values())},
        "splits": splits, "spec": dataclasses.asdict(spec), "provenance": made,
    }


def make_demos(args: dict[str, Any]) -> str:
    """Generate one scenario's expert demonstrations (a task, so the executor runs them too),
    refused like ``roadmimic demos generate``'s when the expert fails too often."""
    out = Path(args["out"])
    datasets.generate(args["scenario"], split="train", episodes=args["episodes"],
                      seed=args["seed"], out=out, force=True,
                      max_failure=datasets.EXPERT_FAILURE_LIMIT)
    return str(out)
