"""The highway-env backend: PettingZoo conformance, frames, records, the expert oracle, failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from roadmimic import envs
from roadmimic.envs.highway import raw_benchmark
from roadmimic.envs.records import KINEMATIC_FIELDS

SCENARIOS = ("highway", "merge", "roundabout", "intersection")
SHORT = {  # overrides that keep each scenario a few seconds long
    "highway": {"timing": {"horizon": 4}, "traffic": {"vehicles": 24}},
    "merge": {"timing": {"horizon": 4}},
    "roundabout": {"timing": {"horizon": 5}},
    "intersection": {"timing": {"horizon": 5}},
}


def rollout(env: envs.RoadmimicEnv, seed: int, policy, label: bool = False):
    """Run one episode; return per step (actions, labels, infos, terminations)."""
    expert = envs.expert_for(env)
    env.reset(seed=seed)
    steps = []
    while env.agents:
        labels = expert.label() if label else None
        actions = policy(env, labels)
        _, _, terms, _, infos = env.step(actions)
        steps.append((actions, labels, infos, terms))
    return steps


def expert_policy(env, labels):
    return labels if labels is not None else envs.expert_for(env).label()


def ends(steps) -> dict[str, str]:
    return {a: info["end"] for _, _, infos, terms in steps for a, info in infos.items()
            if terms.get(a)}


# --- PettingZoo conformance -------------------------------------------------------------------


@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_api(name):
    env = envs.make(name, **SHORT[name])
    parallel_api_test(env, num_cycles=100)
    env.close()


@pytest.mark.parametrize("name", ["highway", "merge"])
def test_parallel_seed(name):
    parallel_seed_test(lambda: envs.make(name, **SHORT[name]))


@pytest.mark.parametrize("name", SCENARIOS)
def test_same_seed_same_episode_bit_for_bit(name):
    def episode(seed):
        env = envs.make(name, **SHORT[name])
        expert = envs.expert_for(env)
        obs, _ = env.reset(seed=seed)
        steps = [(None, obs, None, None, None)]
        while env.agents:
            actions = expert.label()
            obs, rewards, terms, truncs, infos = env.step(actions)
            steps.append((actions, obs, rewards, (terms, truncs),
                          {a: i["record"] for a, i in infos.items()}))
        return steps

    runs = [episode(7) for _ in range(2)]
    assert len(runs[0]) == len(runs[1]) > 1
    for one, two in zip(*runs):
        for x, y in zip(one, two):  # actions, observations, rewards, ends, records
            if isinstance(x, dict) and x and isinstance(next(iter(x.values())), np.ndarray):
                assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
            else:
                assert x == y
    other = episode(8)
    assert other[1][4]["agent_0"] != runs[0][1][4]["agent_0"]


# --- observations, records, frames ------------------------------------------------------------


@pytest.mark.parametrize("name", SCENARIOS)
def test_observations_in_space_and_full_records(name):
    env = envs.make(name, **SHORT[name])
    obs, infos = env.reset(seed=3)
    assert env.agents and set(obs) == set(env.agents)
    for _ in range(3):
        for agent, o in obs.items():
            assert env.observation_space(agent).contains(o)
            record = infos[agent]["record"]
            assert tuple(record) == KINEMATIC_FIELDS
            assert isinstance(record["lane_index"], int) and isinstance(record["leader_id"], str)
            assert record["speed"] >= 0.0
            assert (record["leader_id"] == "") == math.isinf(record["gap"])
        obs, _, _, _, infos = env.step(envs.expert_for(env).label())
        infos = {a: infos[a] for a in env.agents}
        obs = {a: obs[a] for a in env.agents}


def test_highway_frame_lanes_count_from_the_right_and_left_is_positive_y():
    env = envs.make("highway", **SHORT["highway"])
    env.reset(seed=0)
    backend = env.backend
    snap = backend.snapshot()
    row = {sid: i for i, sid in enumerate(snap.ids)}
    lanes = backend.cfg["road"]["lanes"]
    seen_left = 0
    for agent in env.agents:
        sid = env.sim_id(agent)
        rec = snap.records[sid]
        # highway-env lane 0 (its leftmost) is at y = 0; lane k at y = 4k, i.e. ours -4k.
        assert rec["lane_index"] == lanes - 1 - round(-rec["y"] / 4.0)
        assert snap.side_lanes[sid] == (rec["lane_index"] < lanes - 1, rec["lane_index"] > 0)
        ego = next(v for v in backend.road.vehicles if v.roadmimic_id == sid)
        for other in backend.road.vehicles:
            # highway-env lane ids grow to the right: id - 1 is the lane to our left
            if other.lane_index[2] == ego.lane_index[2] - 1:
                dx, dy = snap.xy[row[other.roadmimic_id]] - np.array([rec["x"], rec["y"]])
                ego_dy = -np.sin(rec["heading"]) * dx + np.cos(rec["heading"]) * dy
                assert ego_dy > 2.0
                seen_left += 1
    assert seen_left > 0


def test_lane_change_left_moves_left_and_steering_left_turns_left():
    env = envs.make("highway", **SHORT["highway"])
    env.reset(seed=0)
    codec = env.codec
    keep = codec.encode((0.0, 0.0))
    agent = next(a for a in env.agents if env.backend.snapshot().side_lanes[env.sim_id(a)][0])
    start = env.backend.snapshot().records[env.sim_id(agent)]
    _, _, _, _, infos = env.step({agent: codec.encode((0.0, 1.0))})
    for _ in range(4):
        _, _, _, _, infos = env.step({agent: keep})
    rec = infos[agent]["record"]
    assert rec["lane_index"] == start["lane_index"] + 1
    assert rec["y"] > start["y"] + 3.0

    env = envs.make("merge", **SHORT["merge"])
    env.reset(seed=0)
    agent = env.agents[0]
    start = env.backend.snapshot().records[env.sim_id(agent)]
    _, _, _, _, infos = env.step({agent: np.array([0.0, 0.5], dtype=np.float32)})
    _, _, _, _, infos = env.step({agent: np.array([0.0, 0.5], dtype=np.float32)})
    rec = infos[agent]["record"]
    assert rec["heading"] > start["heading"] + 0.05
    assert rec["y"] > start["y"] and rec["lane_offset"] > start["lane_offset"]


def test_ended_agents_carry_their_last_record_and_reason():
    env = envs.make("merge")
    steps = rollout(env, 1, expert_policy)
    ended = ends(steps)
    assert "arrived" in ended.values()
    last = {a: infos[a] for _, _, infos, terms in steps for a in infos if terms.get(a)}
    # a vehicle that ended reports nothing after; the others drove to the horizon
    seen = {a for _, _, infos, _ in steps for a in infos}
    assert seen - set(last) <= set(steps[-1][2])
    ended_at = {a: k for k, (_, _, _, terms) in enumerate(steps) for a in terms if terms[a]}
    assert all(a not in infos for k, (_, _, infos, _) in enumerate(steps)
               for a in ended_at if k > ended_at[a])
    for info in last.values():
        assert info["end"] == "arrived"
        assert info["record"]["x"] > 370.0  # MergeEnv: the access ramp has been passed
        assert not info["record"]["collided"] and not info["record"]["off_road"]


# --- the expert oracle ------------------------------------------------------------------------


def relabel_agreement(name: str, seed: int, overrides: dict) -> tuple[float, float]:
    """Roll out the expert storing its actions, replay them from the same seed and relabel each
    state: (share of exactly equal labels, max abs difference)."""
    env = envs.make(name, **overrides)
    demo = rollout(env, seed, lambda e, labels: labels, label=True)
    replay = iter(demo)
    relabels = rollout(env, seed, lambda e, labels: next(replay)[0], label=True)
    same, total, worst = 0, 0, 0.0
    for (actions, _, _, _), (_, labels, _, _) in zip(demo, relabels):
        for agent, action in actions.items():
            total += 1
            same += int(np.array_equal(action, labels[agent]))
            worst = max(worst, float(np.max(np.abs(np.asarray(action, float)
                                                   - np.asarray(labels[agent], float)))))
    return same / total, worst


@pytest.mark.parametrize("name,overrides", [
    ("highway", {"timing": {"horizon": 15}}),
    ("roundabout", {}),
    ("intersection", {}),
])
def test_relabelling_reproduces_accel_lane_demonstrations(name, overrides):
    agreement, _ = relabel_agreement(name, 11, overrides)
    print(f"{name}: relabel agreement {agreement:.4f}")
    assert agreement >= 0.99


def test_relabelling_reproduces_accel_steer_demonstrations():
    _, worst = relabel_agreement("merge", 11, {})
    print(f"merge: relabel max abs difference {worst:.3g}")
    assert worst <= 1e-6


def test_expert_queries_do_not_change_the_simulation():
    fixed = lambda env, labels: {a: env.codec.encode((1.0, 0.0)) for a in env.agents}  # noqa: E731
    env = envs.make("highway", **SHORT["highway"])
    quiet = rollout(env, 5, fixed)
    queried = rollout(env, 5, fixed, label=True)
    assert len(quiet) == len(queried)
    for (_, _, i1, _), (_, _, i2, _) in zip(quiet, queried):
        assert all(i1[a]["record"] == i2[a]["record"] for a in i1)


@pytest.mark.parametrize("name,episodes,overrides", [
    ("highway", 2, {"timing": {"horizon": 20}}),
    ("merge", 4, {}),
    ("roundabout", 3, {}),
    ("intersection", 3, {}),
])
def test_expert_drives_without_collisions(name, episodes, overrides):
    env = envs.make(name, **overrides)
    agents = collisions = 0
    for seed in range(episodes):
        steps = rollout(env, 100 + seed, expert_policy)
        result = ends(steps)
        agents += len({a for _, _, infos, _ in steps for a in infos})
        collisions += sum(r in ("collision", "off_road") for r in result.values())
    print(f"{name}: expert collision/off-road {collisions}/{agents} agents")
    assert collisions == 0


# --- a bad learner really fails ---------------------------------------------------------------


def test_full_throttle_crashes():
    env = envs.make("highway", timing={"horizon": 20})
    top = env.codec.encode((env.codec.accel_range[1], 0.0))
    result = ends(rollout(env, 0, lambda e, labels: {a: top for a in e.agents}))
    assert list(result.values()).count("collision") >= len(env.possible_agents) // 2


def test_constant_steering_leaves_the_road():
    env = envs.make("merge")
    left = np.array([0.0, 1.0], dtype=np.float32)
    result = ends(rollout(env, 0, lambda e, labels: {a: left for a in e.agents}))
    assert result and set(result.values()) <= {"off_road", "collision"}
    assert "off_road" in result.values()


# --- rendering and the raw benchmark ----------------------------------------------------------


def test_render_returns_a_picture():
    env = envs.make("roundabout", render_mode="rgb_array", **SHORT["roundabout"])
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 10  # something was drawn
    env.close()


def test_raw_benchmark_counts_agent_steps():
    scenario = envs.load_scenario("intersection")
    result = raw_benchmark(scenario.config(), scenario, steps=4, seed=0)
    assert result["agent_steps"] == 4 * scenario.config()["controlled"]["count"]
    assert result["seconds"] > 0
