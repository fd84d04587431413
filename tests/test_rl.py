"""The RL machinery: parallel sampling, per-vehicle rollouts, GAE, the numpy actor, max-margin."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import torch
from gymnasium import spaces

from roadmimic.agents import ppo
from roadmimic.agents.apprenticeship import max_margin_weights
from roadmimic.agents.tasks import ScenarioEnvs
from roadmimic.data.sampler import Sampler, SamplerError
from roadmimic.envs import load_scenario


def _drive(sampler: Sampler, steps: int, seed: int = 0) -> list[tuple]:
    """Random accel_lane actions for ``steps`` steps; everything the sampler returned."""
    rng = np.random.default_rng(seed)
    live = sampler.reset()
    trace = [(live.slot.tolist(), live.obs.tobytes(), live.first.tolist())]
    for _ in range(steps):
        actions = rng.integers(0, [10, 3], size=(len(live.slot), 2))
        out, live = sampler.step(actions)
        trace.append((out.reward.tobytes(), out.terminated.tolist(), out.truncated.tolist(),
                      out.next_obs.tobytes(), out.end.tolist(), out.finished,
                      live.slot.tolist(), live.obs.tobytes(), live.first.tolist()))
    return trace


def test_highway_sampling_is_the_same_in_one_process_or_two(short_scenario):
    make = ScenarioEnvs(load_scenario(short_scenario("highway", horizon=4)), "train")
    with Sampler(make, [11, 12], workers=1) as one:
        a = _drive(one, 20)
    with Sampler(make, [11, 12], workers=2) as two:
        b = _drive(two, 20)
    assert a == b
    assert any(t[5] for t in a[1:])  # episodes ended and were reset in place


def test_sumo_sampling_is_deterministic_across_runs(short_scenario):
    make = ScenarioEnvs(load_scenario(short_scenario("ring", horizon=5)), "train")
    traces = []
    for _ in range(2):
        with Sampler(make, [3, 4], workers=2) as s:  # libsumo: one simulation per process
            traces.append(_drive(s, 25))
    assert traces[0] == traces[1]


def test_a_dead_worker_is_an_error_not_a_hang(short_scenario, tmp_path, monkeypatch):
    """... and the learner sweeps the working files the killed worker left behind."""
    from roadmimic.core import outputs

    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setenv(outputs.SCRATCH_ENV, str(scratch))  # inherited by the workers
    make = ScenarioEnvs(load_scenario(short_scenario("ring", horizon=5)), "train")
    sampler = Sampler(make, [1, 2], workers=2)
    try:
        live = sampler.reset()
        assert len(list(scratch.iterdir())) == 2  # the learner's SUMO files and the worker's
        os.kill(sampler._procs[0].pid, signal.SIGKILL)
        start = time.monotonic()
        with pytest.raises(SamplerError, match=r"worker 1 \(pid \d+\) died \(exit code -9\)"):
            for _ in range(5):
                _, live = sampler.step(np.tile([6, 1], (len(live.slot), 1)))
        assert time.monotonic() - start < 30
    finally:
        sampler.close()
    assert not list(scratch.iterdir())


@pytest.mark.slow
def test_workers_die_with_the_learner(tmp_path):
    """kill -9 of the learner: its sampler workers see their pipe close and exit."""
    pids = tmp_path / "pids"
    script = textwrap.dedent(f"""
        import os, time
        from roadmimic.data.sampler import Sampler
        from roadmimic.agents.tasks import ScenarioEnvs
        from roadmimic.envs import load_scenario
        if __name__ == "__main__":
            s = Sampler(ScenarioEnvs(load_scenario("highway"), "train"), [1, 2, 3], workers=3)
            open({str(pids)!r}, "w").write(" ".join(str(p.pid) for p in s._procs))
            time.sleep(600)
    """)
    learner = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.monotonic() + 120
        while not (pids.exists() and pids.read_text()) and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = [int(p) for p in pids.read_text().split()]
        assert len(workers) == 2
    finally:
        learner.kill()
        learner.wait()
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(p) for p in workers)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _two_rollouts(make, seeds: list[int], workers: int, policy, act_space):
    with Sampler(make, seeds, workers=workers) as sampler:
        collector = ppo.RolloutCollector(sampler, act_space, 0)
        return collector.collect(policy, 600), collector.collect(policy, 600)


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_rollouts_follow_each_vehicle(short_scenario, workers):
    """On the on-ramp vehicles arrive and leave: every row is a live vehicle's, a row's
    successor is the same vehicle's next step, and trajectories never cross an end — also when
    each worker collects its share and the learner joins them."""
    path = short_scenario("onramp", horizon=20)
    make = ScenarioEnvs(load_scenario(path), "train")
    env = make(0)
    obs_space, act_space = env.observation_space("agent_0"), env.action_space("agent_0")
    env.close()
    policy = ppo.make_policy(obs_space, act_space, (16,))
    seeds = [5, 6][:workers]
    first, second = _two_rollouts(make, seeds, workers, policy, act_space)
    if workers > 1:  # the same seed, workers and envs: the same rows
        again = _two_rollouts(make, seeds, workers, policy, act_space)
        for ours, theirs in zip((first, second), again):
            for field in dataclasses.fields(ours):
                assert np.array_equal(getattr(ours, field.name), getattr(theirs, field.name))
        assert set(first.traj % workers) == set(range(workers))  # every worker's rows
    for roll in (first, second):
        has = roll.successor >= 0
        assert has.any() and (~has).any()
        assert np.array_equal(roll.obs[roll.successor[has]], roll.next_obs[has])
        assert np.array_equal(roll.traj[roll.successor[has]], roll.traj[has])
        assert np.array_equal(roll.step[roll.successor[has]], roll.step[has] + 1)
        assert not (roll.terminated | roll.truncated)[has].any()
    # a vehicle driving when the first rollout ended goes on in the second, same trajectory
    carried = set(first.traj[first.successor < 0]) & set(second.traj[second.step > 0])
    assert carried
    assert set(second.traj) - set(first.traj)  # ... and new vehicles start new ones


def _two_vehicles() -> ppo.Rollout:
    """A runs 3 steps and is truncated (time limit), B runs 2 and crashes."""
    n = 5  # rows: A0 B0 A1 B1 A2
    return ppo.Rollout(
        obs=np.zeros((n, 1), np.float32), actions=np.zeros(n, np.int64),
        executed=np.zeros(n, np.int64), next_obs=np.zeros((n, 1), np.float32),
        env_reward=np.zeros(n), terminated=np.array([0, 0, 0, 1, 0], bool),
        truncated=np.array([0, 0, 0, 0, 1], bool), failed=np.array([0, 0, 0, 1, 0], bool),
        successor=np.array([2, 3, 4, -1, -1]), traj=np.array([0, 1, 0, 1, 0]),
        step=np.array([0, 0, 1, 1, 2]))


def test_gae_bootstraps_truncations_and_not_terminations():
    """Two vehicles: A runs 3 steps and is truncated (time limit), B runs 2 and crashes."""
    roll = _two_vehicles()
    rewards = np.array([1.0, 2.0, 1.0, 2.0, 1.0])
    values = np.array([0.5, 0.4, 0.6, 0.3, 0.7])
    next_values = np.array([0.6, 0.3, 0.7, 9.0, 0.8])  # B1's is never used: it terminated
    g, lam = 0.9, 0.8
    adv, ret = ppo.advantages(roll, rewards, values, next_values, gamma=g, lam=lam,
                              terminal_value=-1.0)
    d = rewards + g * np.array([0.6, 0.3, 0.7, -1.0, 0.8]) - values
    expected = np.array([d[0] + g * lam * (d[2] + g * lam * d[4]), d[1] + g * lam * d[3],
                         d[2] + g * lam * d[4], d[3], d[4]])
    assert np.allclose(adv, expected)
    assert np.allclose(ret, expected + values)


def test_reward_scale_divides_by_the_rms_of_the_returns_never_shifts():
    """The same two vehicles: returns are summed along each trajectory in the rollout, and the
    scale is their running root mean square over every rollout so far."""
    from roadmimic.agents.rl import RunningScale

    roll = _two_vehicles()
    g = 0.5
    returns = ppo.discounted_returns(roll, np.array([1.0, 2.0, 1.0, 2.0, 1.0]), g)
    assert np.allclose(returns, [1 + g + g * g, 2 + 2 * g, 1 + g, 2, 1])
    scale = RunningScale()
    assert scale.update(np.zeros(3)) == 1.0  # nothing to scale by yet
    assert scale.update(np.array([3.0, -4.0])) == pytest.approx(np.sqrt(25 / 5))
    assert scale.update(np.array([5.0])) == pytest.approx(np.sqrt(50 / 6))


@pytest.mark.parametrize("space", [spaces.MultiDiscrete([10, 3]), spaces.Discrete(4),
                                   spaces.Box(-1, 1, (2,), np.float32)])
def test_the_numpy_actor_samples_the_policy_distribution(space):
    obs_space = spaces.Box(-10, 10, (6,), np.float32)
    policy = ppo.make_policy(obs_space, space, (16, 16))
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    obs = np.tile(np.linspace(-1, 1, 6, dtype=np.float32), (20_000, 1))
    actor = ppo.Actor(policy, space)
    draws, executed = actor(obs, np.random.default_rng(0))
    logp = actor.log_prob(obs[:50], draws[:50])
    _, log_prob, _ = policy.evaluate_actions(torch.as_tensor(obs[:50]),
                                             ppo.action_tensor(draws[:50]))
    # the actor's log-probability of its own draws is the one PPO's ratio is taken against
    assert np.allclose(logp[:50], log_prob.detach().numpy(), atol=1e-4)
    assert np.array_equal(executed, ppo.clip_to_space(draws, space))
    dist = policy.get_distribution(torch.as_tensor(obs[:1]))
    if isinstance(space, spaces.Box):
        mean = dist.distribution.mean.detach().numpy()[0]
        std = dist.distribution.stddev.detach().numpy()[0]
        assert np.allclose(draws.mean(0), mean, atol=0.05)
        assert np.allclose(draws.std(0), std, rtol=0.05)
        return
    parts = dist.distribution if isinstance(space, spaces.MultiDiscrete) else [dist.distribution]
    columns = draws.reshape(len(draws), -1).T
    for component, column in zip(parts, columns):
        probs = component.probs.detach().numpy()[0]
        freq = np.bincount(column, minlength=len(probs)) / len(column)
        assert np.allclose(freq, probs, atol=0.015)
    # deterministic acting takes each component's most probable action
    mode = ppo.sample_actions(policy, obs[:1], True)
    assert mode.shape == draws[:1].shape
    assert mode.reshape(-1).tolist() == [int(np.argmax(c.probs.detach().numpy()[0]))
                                         for c in parts]


def test_max_margin_weights_known_answers():
    mu_e = np.array([1.0, 0.0])
    assert np.allclose(max_margin_weights(mu_e, [np.zeros(2)]), [1.0, 0.0])
    # mu_E - mu_j = (1, -1) and (1, 1): the nearest hull point to 0 is (1, 0)
    w = max_margin_weights(mu_e, [np.array([0.0, 1.0]), np.array([0.0, -1.0])])
    assert np.allclose(w, [1.0, 0.0], atol=1e-6)
    # the expert inside the hull of the learners: no margin left
    w = max_margin_weights(mu_e, [np.array([2.0, 0.0]), np.array([0.0, 0.0])])
    assert np.allclose(w, 0.0, atol=1e-6)


def test_maxent_weight_step_known_answer():
    """One ascent step on the log-likelihood: w + lr (mu_E - mu - l2 w) / ||mu_E||, margin
    ||mu_E - mu||; its sign moves w toward the expert's features."""
    import types

    from roadmimic.agents import make_agent

    agent = make_agent("maxent", seed=0, reward_learning_rate=0.5, reward_l2=0.1)
    agent.mu_expert = np.array([3.0, 4.0])  # ||mu_E|| = 5
    agent.linear = types.SimpleNamespace(w=torch.tensor([1.0, -1.0]))
    w, margin = agent.choose_weights(np.array([1.0, 1.0]))
    # gradient (3 - 1 - 0.1, 4 - 1 + 0.1) = (1.9, 3.1)
    assert np.allclose(w, [1.0 + 0.5 * 1.9 / 5, -1.0 + 0.5 * 3.1 / 5])
    assert margin == pytest.approx(13 ** 0.5)


def test_a_crash_enters_the_absorbing_state_until_the_horizon():
    """Feature matching: a vehicle that crashes at age T spends ages T+1..H-1 in the absorbing
    state, in its feature expectations and in PPO's terminal value."""
    from roadmimic.agents import make_agent
    from roadmimic.agents.feature_matching import LinearReward, absorbing_weight

    g = 0.9
    assert absorbing_weight(2, 5, g) == pytest.approx(g**2 + g**3 + g**4)
    assert absorbing_weight(7, 5, g) == 0.0
    assert np.allclose(absorbing_weight(np.array([0, 4]), 5, 1.0), [5, 1])
    # A (3 steps, truncated) and B (crashed at age 1), horizon 5: phi = [1, u, u^2, absorbing]
    agent = make_agent("maxent", seed=0, gamma=g)
    agent.linear, agent.horizon = LinearReward(1), 5
    agent._partial, agent._finished = {}, []
    roll = _two_vehicles()
    agent._accumulate(roll)
    b, a = agent._finished  # in the order they ended: B at row 3, A at row 4
    assert np.allclose(a, [1 + g + g**2, 0, 0, 0])  # a time limit is not the absorbing state
    assert np.allclose(b, [1 + g, 0, 0, g**2 + g**3 + g**4])  # ages 2..4 absorbed
    # PPO's value after B's crash: the absorbing reward for ages 2..4, discounted from age 2
    agent.linear.w[-1] = 2.0
    assert agent.terminal_value(roll)[3] == pytest.approx(2.0 * (1 + g + g**2))


@pytest.mark.slow
def test_overlapped_training_is_deterministic_within_budget_and_weighs_stale_rows(
        short_scenario, tmp_path):
    """With 2 workers the worker samples the next rollout while the learner updates: the rows
    it drew with the previous policy are marked stale and PPO takes its ratio against that
    policy; two runs with one seed train the same weights, and the budget holds."""
    from roadmimic import agents
    from roadmimic.agents.tasks import scenario_task
    from roadmimic.data import datasets

    path = short_scenario("highway", horizon=8)
    datasets.generate(path, split="train", episodes=2, seed=0, out=tmp_path / "demos")
    demos = datasets.load(tmp_path / "demos")

    def train():
        task = scenario_task(path, demonstrations=demos, seed=3,
                             budget=agents.Budget(env_steps=2_500))
        return agents.make_agent("gail", seed=3, workers=2, rollout_steps=400, n_epochs=1,
                                 disc_epochs=1).train(task)

    first, second = train(), train()
    assert first.usage.env_steps <= 2_500 and first.usage.env_steps > 1_500
    for a, b in zip(first.policy.state_dict().values(), second.policy.state_dict().values()):
        assert torch.equal(a, b)
    assert [r["env_steps"] for r in first.curve] == [r["env_steps"] for r in second.curve]

    make = ScenarioEnvs(load_scenario(path), "train")
    env = make(0)
    act_space = env.action_space("agent_0")
    env.close()
    with Sampler(make, [1, 2], workers=2) as sampler:
        collector = ppo.RolloutCollector(sampler, act_space, 0, overlap=True, learner_share=0.3)
        rollouts = [collector.collect(first.policy, 300, next_too=lambda: True) for _ in range(2)]
        collector.finish()
    assert not rollouts[0].stale.any()  # the first rollout is all the current policy's
    stale = rollouts[1].stale
    assert stale.any() and not stale.all()
    current = np.zeros(len(stale), np.float32)
    old = rollouts[1].old_log_prob(current)
    assert np.array_equal(old[stale], rollouts[1].log_prob[stale]) and not old[~stale].any()
