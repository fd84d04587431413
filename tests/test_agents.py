"""The agent API and the methods, on CartPole through the one-agent adapter and on SUMO's ring."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test

from roadmimic import agents
from roadmimic.agents import (
    METHODS,
    Budget,
    BudgetExceeded,
    NeedNotDeclared,
    load_agent,
    make_agent,
)
from roadmimic.agents.adapters import GymParallelEnv, cartpole_expert
from roadmimic.agents.tasks import gym_task, scenario_task
from roadmimic.agents.testing import check_agent
from roadmimic.data.rollout import collect
from tests.helpers import TINY_BUDGET, cartpole_task, mean_return

TINY_RL = {"rollout_steps": 256, "batch_size": 64, "n_epochs": 2}
TINY = {"bc": {"epochs": 3, "hidden": (32, 32)},
        "dagger": {"epochs": 3, "rounds": 2, "episodes_per_round": 1, "hidden": (32, 32)}}


def test_one_agent_adapter_passes_pettingzoo_api_test():
    parallel_api_test(GymParallelEnv(gym.make("CartPole-v1")), num_cycles=200)


def test_scripted_cartpole_expert_is_perfect():
    env = GymParallelEnv(gym.make("CartPole-v1"), expert=cartpole_expert)
    oracle = env.oracle()
    roll = collect(env, lambda obs, labels: labels, episodes=5, seed=3, oracle=oracle)
    assert roll.returns == [500.0] * 5


@pytest.mark.parametrize("method", ["bc", "dagger"])
def test_bc_and_dagger_solve_cartpole(method):
    settings = {"rounds": 4, "episodes_per_round": 2} if method == "dagger" else {}
    agent = make_agent(method, seed=0, hidden=(64, 64), **settings).train(
        cartpole_task(budget=Budget()))
    assert mean_return(agent) >= 475
    assert agent.curve and "val_loss" in agent.curve[-1]


# expert and constant_velocity need a roadmimic env: they are checked on the ring below
@pytest.mark.parametrize("method", sorted(set(METHODS) - {"expert", "constant_velocity"}))
def test_every_method_passes_the_conformance_check(method):
    settings = TINY.get(method, TINY_RL if method not in ("random",) else {})
    report = check_agent(lambda: make_agent(method, seed=3, **settings),
                         lambda: cartpole_task(seed=1))
    assert report["steps_checked"] > 5


@pytest.fixture(scope="module")
def ring_demos(tmp_path_factory, scenario_copy):
    """A short ring and its demonstrations, made once for the module."""
    from roadmimic.data import datasets

    path = scenario_copy(tmp_path_factory.mktemp("ring"), "ring", 8)
    datasets.generate(path, split="train", episodes=2, seed=0, out=path.parent / "demos")
    return path, datasets.load(path.parent / "demos")


@pytest.mark.parametrize("method", ["expert", "constant_velocity", "bc"])
def test_conformance_on_the_sumo_ring(method, ring_demos):
    path, demos = ring_demos

    def task():
        return scenario_task(path, demonstrations=demos, seed=0)

    report = check_agent(lambda: make_agent(method, seed=1, **TINY.get(method, {})), task)
    assert 5 < report["steps_checked"] <= 16  # 8 s at 0.5 s per policy step


def test_bc_gets_no_simulator_and_dagger_counts_its_queries():
    task = cartpole_task()
    view = task.for_agent(make_agent("bc"))
    with pytest.raises(NeedNotDeclared, match="env_access"):
        view.make_env()
    with pytest.raises(NeedNotDeclared, match="expert_queries"):
        view.expert(None)
    dagger = make_agent("dagger", seed=0, **TINY["dagger"]).train(task)
    assert dagger.usage.expert_queries == dagger.usage.env_steps > 0


def test_budgets_stop_methods():
    # The env and the oracle refuse to go past the budget ...
    task = cartpole_task(budget=Budget(env_steps=10, expert_queries=3))
    env = task.make_env()
    env.reset(seed=0)
    oracle = task.expert(env)
    oracle.label()
    oracle.label()
    oracle.label()
    with pytest.raises(BudgetExceeded, match="expert_queries budget of 3"):
        oracle.label()
    for _ in range(10):
        env.step({"agent_0": 0} if env.agents else {})
        if not env.agents:
            env.reset()
    with pytest.raises(BudgetExceeded, match="env_steps budget of 10"):
        env.step({"agent_0": 0})
    # ... and methods stop within it.
    dagger = make_agent("dagger", seed=0, **{**TINY["dagger"], "rounds": 10})
    dagger.train(cartpole_task(budget=Budget(expert_queries=300)))
    # (a budget is charged before it is spent, so usage never passes it: these say the method
    # spent it and then stopped, not that it stopped at once)
    assert dagger.usage.expert_queries == 300 and len(dagger.extra["round_agreement"]) < 10
    gail = make_agent("gail", seed=0, **TINY_RL)
    gail.train(cartpole_task(budget=Budget(env_steps=700)))
    # rounds of 256 env steps: two fit in 700, a third would not
    assert gail.usage.env_steps == 512 and len(gail.curve) == 2
    bc = make_agent("bc", seed=0, **TINY["bc"]).train(cartpole_task(budget=Budget(
        demo_transitions=120)))
    assert bc.usage.demo_transitions == 120


def test_gaifo_never_uses_expert_actions():
    def train(scramble: bool):
        task = cartpole_task(seed=2, budget=Budget(env_steps=1024))
        if scramble:
            demos = task.demonstrations()
            task = task.with_demonstrations(dataclasses.replace(demos, actions=1 - demos.actions))
        return make_agent("gaifo", seed=0, **TINY_RL).train(task)

    a, b = train(False), train(True)
    assert len(a.curve) >= 2  # more than one round: the policy trained on the learned reward
    for name, module in a.modules().items():  # the policy's too, not only the discriminator's
        theirs = b.modules()[name].state_dict()
        for key, value in module.state_dict().items():
            assert torch.equal(value, theirs[key]), (name, key)


@pytest.mark.parametrize("method", ["airl", "gail", "gaifo"])
def test_learned_rewards_are_queryable_and_saved(method, tmp_path):
    """The adversarial methods' rewards: higher on the expert's transitions than on states far
    from them (a label or sign flipped in the discriminator reverses that), and the same after
    the policy directory is loaded again."""
    demos = cartpole_task().demonstrations()
    agent = make_agent(method, seed=0, **TINY_RL).train(cartpole_task())
    r = agent.reward(demos.obs, demos.actions, demos.next_obs)
    assert r.shape == (len(demos.obs),) and np.isfinite(r).all()
    rng = np.random.default_rng(0)
    far = rng.uniform(-2, 2, demos.obs.shape).astype(np.float32)  # the expert stays upright
    far_next = rng.uniform(-2, 2, demos.obs.shape).astype(np.float32)
    assert r.mean() > agent.reward(far, demos.actions, far_next).mean()
    agent.save(tmp_path / method)
    again = load_agent(tmp_path / method)
    assert np.array_equal(again.reward(demos.obs, demos.actions, demos.next_obs), r)


def test_apprenticeship_reward_weights_are_saved(tmp_path):
    obs = np.zeros((3, 4), np.float32)
    appr = make_agent("apprenticeship", seed=0, **TINY_RL).train(cartpole_task())
    appr.save(tmp_path / "appr")
    again = load_agent(tmp_path / "appr")
    assert np.array_equal(again.reward_weights(), appr.reward_weights())
    assert again.extra["margins"] == appr.extra["margins"]
    assert np.allclose(again.reward(obs, None, obs), appr.reward(obs, None, obs))


def test_methods_are_registered_with_their_needs():
    assert {"bc", "dagger", "apprenticeship", "maxent", "airl", "gail", "gaifo", "expert",
            "random", "constant_velocity"} <= set(METHODS)
    assert agents.BC.needs == {"demonstrations"}
    assert "expert_queries" not in agents.GAIL.needs | agents.GAIfO.needs | agents.AIRL.needs


def pendulum_task(seed: int = 0):
    """A Box-action task: Pendulum-v1 with a damping 'expert' (enough for conformance)."""
    return gym_task("Pendulum-v1", lambda o: np.clip([-1.5 * o[2]], -2, 2).astype(np.float32),
                    demo_episodes=2, seed=seed, budget=TINY_BUDGET)


@pytest.mark.parametrize("method, settings", [
    ("bc", {"head": "gaussian", "history": 3}),
    ("bc", {"head": "mixture", "components": 3}),
    ("bc", {"head": "categorical", "bins": 11}),
    ("gail", {}),
    ("airl", {}),
])
def test_box_actions_heads_and_history_pass_the_conformance_check(method, settings):
    base = TINY.get(method, TINY_RL)
    report = check_agent(lambda: make_agent(method, seed=0, **{**base, **settings}),
                         pendulum_task, max_steps=50)
    assert report["steps_checked"] == 50


def test_categorical_bc_does_not_average_two_modes():
    """An expert that steers hard left or hard right at random: Gaussian BC's mean is 'straight
    ahead', an action the expert never takes; the categorical head keeps to the two modes."""
    rng = np.random.default_rng(0)
    n = 2000
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    acts = np.where(rng.random(n) < 0.5, -1.8, 1.8).astype(np.float32)[:, None]
    from roadmimic.data.transitions import Transitions

    demos = Transitions(obs=obs, actions=acts, next_obs=obs, done=np.zeros(n, bool),
                        traj=np.arange(n) // 100, step=np.arange(n) % 100)
    task = pendulum_task().with_demonstrations(demos)
    for head, near_mode in (("gaussian", False), ("categorical", True), ("mixture", True)):
        agent = make_agent("bc", seed=0, head=head, epochs=15, hidden=(32, 32)).train(task)
        chosen = np.array([agent.act({"a": o})["a"][0] for o in obs[:200]])
        assert (np.abs(np.abs(chosen) - 1.8).mean() < 0.3) == near_mode, head
