"""Parallel sampling: ``--workers N`` writes the dataset one process writes, byte for byte."""

from __future__ import annotations

import json

import pytest

from roadmimic.bench.cli import main
from roadmimic.core.outputs import OutputError
from roadmimic.data import datasets


@pytest.mark.parametrize("name,horizon,policy", [("ring", 10, "expert"),
                                                 ("highway", 3, "random")])
def test_two_workers_write_the_same_dataset_as_one(short_scenario, tmp_path, name, horizon,
                                                   policy):
    scenario = short_scenario(name, horizon)
    made = {}
    for workers in (1, 2):
        out = tmp_path / f"workers-{workers}"
        made[workers] = datasets.generate(scenario, split="train", episodes=3, seed=5, out=out,
                                          policy=policy, workers=workers)
    one, two = (tmp_path / f"workers-{w}" for w in (1, 2))
    assert (one / datasets.DATA_FILE).read_bytes() == (two / datasets.DATA_FILE).read_bytes()
    assert (one / datasets.META_FILE).read_text() == (two / datasets.META_FILE).read_text()
    assert made[2].metadata["counts"]["episodes"] == 3
    assert datasets.check(two)["counts"] == made[1].metadata["counts"]
    # --force keeps its meaning with workers: refused without it, replaced with it
    with pytest.raises(OutputError, match="already exists"):
        datasets.generate(scenario, split="train", episodes=1, seed=5, out=two, workers=2)
    datasets.generate(scenario, split="train", episodes=1, seed=6, out=two, workers=2,
                      force=True)
    assert datasets.check(two)["counts"]["episodes"] == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_episodes_do_not_depend_on_the_episodes_before(short_scenario, tmp_path):
    """A worker samples any subset of the episodes, so each must stand alone (random policy
    included): the first two episodes of a three-episode dataset are those of a two-episode one."""
    scenario = short_scenario("highway", 3)
    for n in (2, 3):
        datasets.generate(scenario, split="train", episodes=n, seed=1, out=tmp_path / str(n),
                          policy="random")
    two, three = (datasets.load(tmp_path / str(n)) for n in (2, 3))
    assert (three.actions[:len(two)] == two.actions).all()
    assert (three.obs[:len(two)] == two.obs).all()


def test_perf_sample_reports_each_worker_count(short_scenario, capsys):
    scenario = short_scenario("ring", 5)
    assert main(["perf", "sample", str(scenario), "--workers", "1,2", "--episodes", "2",
                 "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["workers"] for r in rows] == [1, 2]
    assert rows[0]["transitions"] == rows[1]["transitions"] > 0
    assert all(r["agent_steps_per_s"] == pytest.approx(r["transitions"] / r["seconds"])
               for r in rows)


@pytest.mark.slow
def test_perf_train_reports_sampling_against_training(short_scenario, capsys):
    """One run per worker count: the env driven by the untrained policy, then training, with
    where the training time went; DAgger (one process) alike."""
    scenario = str(short_scenario("ring", 5))
    assert main(["perf", "train", "gail", scenario, "--workers", "1,2", "--steps", "3000",
                 "--set", "rollout_steps=500", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["workers"] for r in rows] == [1, 2]
    for r in rows:
        assert r["env_agent_steps_per_s"] > 0 and r["train_agent_steps_per_s"] > 0
        assert r["efficiency"] == pytest.approx(
            r["train_agent_steps_per_s"] / r["env_agent_steps_per_s"])
        assert 0 < r["train_env_steps"] <= 3000
        assert {"startup", "sampling", "policy_update", "reward_update"} <= set(r["timing_seconds"])
    assert main(["perf", "train", "dagger", scenario, "--steps", "1500", "--set", "rounds=2",
                 "--set", "epochs=2", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["timing_seconds"]["policy_update"] > 0 and row["timing_seconds"]["sampling"] > 0


@pytest.mark.parametrize("argv,message", [
    (["perf", "train", "bc", "ring"], "perf train measures the methods that sample the env"),
    (["perf", "train", "dagger", "ring", "--envs-per-worker", "2"],
     "dagger runs one env per worker: it takes no --envs-per-worker"),
    (["demos", "generate", "ring", "--episodes", "1", "--seed", "0", "--out", "x",
      "--workers", "0"], "--workers must be in [1, 256], got 0"),
    (["perf", "sample", "ring", "--workers", "1,two"], "--workers must be whole numbers"),
    (["perf", "env", "ring", "--compare-stock"], "only highway-env scenarios"),
])
def test_bad_worker_and_engine_options_are_one_line_usage_errors(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]


def _weights(agent) -> list:
    return [v.numpy().copy() for v in agent.net.state_dict().values()]


@pytest.mark.slow
def test_dagger_rolls_out_in_two_workers_deterministically_within_budget():
    """DAgger's episodes spread over two processes: it still solves CartPole, counts a query per
    labelled state within the budget, and the same seed trains the same weights."""
    from roadmimic.agents import make_agent
    from roadmimic.agents.api import Budget
    from tests.helpers import cartpole_task, mean_return

    settings = {"rounds": 4, "episodes_per_round": 2, "workers": 2}
    trained = [make_agent("dagger", seed=0, **settings).train(
        cartpole_task(budget=Budget(env_steps=6000, expert_queries=6000))) for _ in range(2)]
    one = trained[0]
    assert 0 < one.usage.expert_queries == one.usage.env_steps <= 6000
    assert all((a == b).all() for a, b in zip(_weights(one), _weights(trained[1])))
    assert mean_return(one) >= 400


def test_dagger_with_workers_scores_its_rounds_on_traffic(short_scenario):
    """On the SUMO ring (physical-unit mistakes, a budget cut mid-round): each worker's env labels
    its own states and the rounds' own-rollout errors are scored."""
    from roadmimic import envs
    from roadmimic.agents import make_agent
    from roadmimic.agents.api import Budget
    from roadmimic.agents.tasks import scenario_task

    scenario = short_scenario("ring", 10)
    demos = datasets.load(datasets.generate(scenario, split="train", episodes=2, seed=0,
                                            out=scenario.parent / "demos").path)
    task = scenario_task(envs.load_scenario(scenario), demonstrations=demos, seed=0,
                         budget=Budget(env_steps=700, expert_queries=700))
    agent = make_agent("dagger", seed=0, rounds=6, episodes_per_round=2, epochs=2,
                       hidden=(32, 32), workers=2).train(task)
    assert 0 < agent.usage.env_steps == agent.usage.expert_queries <= 700
    scored = [e for e in agent.extra["round_on_policy_error"] if e is not None]
    assert scored and all(0 <= e <= 1 for e in scored)
