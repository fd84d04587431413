"""Calibration baselines: valid actions for every live agent, seeded, and worse than the expert."""

from __future__ import annotations

import numpy as np

from roadmimic import envs
from roadmimic.data.drivers import DRIVERS


def _rollout(scenario, policy_name, seed=0):
    env = envs.make(scenario, seed=seed)
    policy = DRIVERS[policy_name](env, seed=seed)
    obs, _ = env.reset(seed=seed)
    actions_seen, ends, progress = [], [], 0.0
    try:
        while env.agents:
            actions = policy.act({a: obs[a] for a in env.agents})
            assert set(actions) == set(env.agents)
            for a in actions.values():
                assert env.action_space("agent_0").contains(a)
            actions_seen.append(actions)
            obs, _, terms, _, infos = env.step(actions)
            ends += [infos[a].get("end") for a in terms if terms[a]]
            progress += sum(infos[a]["record"]["speed"] for a in infos)
    finally:
        env.close()
    return actions_seen, ends, progress


def test_random_is_seeded_and_makes_less_progress_than_the_expert(short_scenario):
    ring = short_scenario("ring", 30)
    first, _, progress = _rollout(ring, "random", seed=3)
    again, _, _ = _rollout(ring, "random", seed=3)
    assert len(first) == len(again) > 0
    assert all(a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
               for a, b in zip(first, again))
    _, expert_ends, expert_progress = _rollout(ring, "expert", seed=3)
    assert "collision" not in expert_ends and progress < expert_progress


def test_constant_velocity_commands_no_acceleration_and_its_own_lane(short_scenario):
    actions, _, _ = _rollout(short_scenario("ring", 5), "constant_velocity")
    env = envs.make("ring")
    assert actions and all(step for step in actions)
    assert all(env.codec.decode(a) == (0.0, 0.0) for step in actions for a in step.values())
