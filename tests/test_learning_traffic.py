"""The RL-based methods learn to drive SUMO's ring from expert demonstrations.

Marked ``learning`` (several minutes each): ``scripts/test -m learning``. The thresholds are the
RL issue's targets, judged on the train split's evaluation seeds with the board's normalisation
(expert = 1, random = 0, ``bench.boards.scores``).
"""

from __future__ import annotations

import pytest

from roadmimic import agents, envs
from roadmimic.agents.tasks import scenario_task
from roadmimic.bench.boards import scores
from roadmimic.bench.scoring import evaluation
from roadmimic.data import datasets

pytestmark = pytest.mark.learning

STEPS = 300_000  # env agent-steps; the issue allows up to 1e6
EPISODES = 5


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    out = tmp_path_factory.mktemp("ring") / "demos"
    datasets.generate("ring", split="train", episodes=20, seed=0, out=out)
    scenario = envs.load_scenario("ring")
    refs = {m: _evaluate(agents.make_agent(m, seed=0), scenario) for m in ("expert", "random")}
    return {"demos": datasets.load(out), "scenario": scenario, "refs": refs}


def _evaluate(agent, scenario):
    return evaluation.evaluate_policy(agent, scenario, split="train", episodes=EPISODES,
                                      seed=1000)["metrics"]


def _train(method, ring, **settings):
    task = scenario_task(ring["scenario"], demonstrations=ring["demos"], seed=0,
                         budget=agents.Budget(env_steps=STEPS))
    agent = agents.make_agent(method, seed=0, **settings).train(task)
    assert agent.usage.env_steps <= STEPS
    metrics = _evaluate(agent, ring["scenario"])
    return metrics, scores._family_scores(metrics, ring["refs"])


@pytest.mark.parametrize("method", ["gail", "airl", "gaifo"])
def test_adversarial_methods_drive_the_ring_like_the_expert(method, ring):
    metrics, family = _train(method, ring)
    assert metrics["collision_rate"] <= 0.05
    assert metrics["progress"] >= 0.9
    assert family["realism"] >= 0.8


@pytest.mark.parametrize("method", ["apprenticeship", "maxent"])
def test_linear_irl_keeps_moving_without_crashing_more_than_random(method, ring):
    metrics, _ = _train(method, ring)
    assert metrics["progress"] >= 0.8
    assert metrics["collision_rate"] <= ring["refs"]["random"]["collision_rate"]
