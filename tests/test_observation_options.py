"""Opt-in observation blocks: off, nothing changes (observations, hashes); on, they are appended and
say what the expert reads (the leader's gap is the record's gap, the route's turn is the route's)."""

from __future__ import annotations

import numpy as np
import pytest

from roadmimic import envs
from roadmimic.envs.observation import OPTION_LAYOUT, ObservationBuilder, Snapshot
from roadmimic.envs.scenario import OBSERVATION_OPTIONS, SCHEMA

CFG = {"neighbours": 1, "radius": 50.0, "ego_features": ["speed"], "neighbour_features":
       ["present", "dx"], "distance_scale": 10.0, "speed_scale": 5.0}


def _snapshot(extras: dict) -> Snapshot:
    record = {"x": 0.0, "y": 0.0, "heading": 0.0, "speed": 10.0, "accel": 0.0, "lane_index": 0,
              "lane_offset": 0.0, "length": 5.0, "width": 2.0, "leader_id": "", "gap": np.inf,
              "collided": False, "off_road": False}
    return Snapshot(ids=["ego"], xy=np.zeros((1, 2)), heading=np.zeros(1), speed=np.full(1, 10.0),
                    visible=np.ones(1, bool), records={"ego": record},
                    lane_heading={"ego": 0.0}, side_lanes={"ego": (False, False)}, extras=extras)


def test_blocks_are_appended_scaled_in_a_fixed_order():
    builder = ObservationBuilder({**CFG, "signals": True, "lane_end": True}, (-6.0, 3.0))
    assert builder.size == 1 + 2 + 3 + 3
    names = builder.feature_names()
    assert names[3:] == [n for o in ("lane_end", "signals") for n, _ in OPTION_LAYOUT[o]]
    obs = builder.build(_snapshot({"ego": {"lane_end": (1.0, 40.0, -1.0),
                                           "signals": (1.0, 0.0, 25.0)}}), ["ego"])[0]
    # speed 10 / 5; no neighbour (zeros); metres / 10; flags and sides as they are
    np.testing.assert_allclose(obs, [2.0, 0, 0, 1.0, 4.0, -1.0, 1.0, 0.0, 2.5])
    # an agent the backend gave nothing for (e.g. one that just ended) gets zeros
    assert not builder.build(_snapshot({}), ["ego"])[0][3:].any()


@pytest.mark.parametrize("name, size", [("merge", 42), ("ring", 42), ("highway", 66)])
def test_options_off_change_neither_the_hash_nor_the_observation(name, size):
    """Naming an option that is off changes nothing (highway has lane_neighbours on: 24 more)."""
    scenario = envs.load_scenario(name)
    on = scenario.config()["observation"]
    fields = SCHEMA["observation"].schema
    off = envs.load_scenario(name, observation={
        o: False for o in OBSERVATION_OPTIONS
        if not on.get(o) and scenario.backend in (fields[o].only or (scenario.backend,))})
    assert off.hash == scenario.hash
    seen = []
    for each in (scenario, off):  # one after the other: libsumo runs one simulation per process
        env = envs.make(each, seed=0)
        try:
            assert env.observation_space("agent_0").shape == (size,)
            obs, _ = env.reset(seed=3)
            expert, steps = envs.expert_for(env), [obs]
            for _ in range(5):
                obs, *_ = env.step(expert.label())
                steps.append(obs)
            seen.append(steps)
        finally:
            env.close()
    for mine, theirs in zip(*seen, strict=True):
        assert mine.keys() == theirs.keys()
        for agent in mine:
            np.testing.assert_array_equal(mine[agent], theirs[agent])


@pytest.mark.parametrize("name, options", [
    ("highway", ["lane_neighbours", "lane_end", "route"]),
    ("onramp", ["lane_neighbours", "lane_end", "route", "signals"]),
])
def test_blocks_follow_the_default_observation_and_read_like_the_expert(name, options):
    """The same seed and actions: the first 42 values are the default observation, unchanged
    (the queries change nothing), and the own leader's gap is the kinematic record's."""
    plain = envs.make(envs.load_scenario(name, observation={o: False for o in options}), seed=0)
    rich = None
    try:
        obs, _ = plain.reset(seed=3)
        expert = envs.expert_for(plain)
        actions, seen = [], [obs]
        for _ in range(12):
            actions.append(expert.label())
            obs, *_ = plain.step(actions[-1])
            seen.append(obs)
        plain.close()
        rich = envs.make(envs.load_scenario(name, observation={o: True for o in options}),
                         seed=0)
        obs, infos = rich.reset(seed=3)
        names = rich.observer.feature_names()
        gap, scale = names.index("leader_gap"), rich.cfg["observation"]["distance_scale"]
        checked = 0
        for t in range(13):
            for agent, o in obs.items():
                np.testing.assert_array_equal(o[:42], seen[t][agent])
                record = infos[agent]["record"]
                if o[names.index("leader_present")] and 0 < record["gap"] < 9 * scale:
                    assert o[gap] * scale == pytest.approx(record["gap"], abs=1e-3)
                    checked += 1
            if t < 12:
                obs, _, _, _, infos = rich.step(actions[t])
        assert checked > 0
    finally:
        rich is not None and rich.close()


def test_route_block_tells_the_turn_each_intersection_agent_then_makes():
    """The sign of the final turn at the start is the way the expert then turns (heading change
    of the kinematic record, + left), for every agent that gets through the crossing."""
    env = envs.make(envs.load_scenario("intersection", observation={"route": True}), seed=0)
    try:
        obs, infos = env.reset(seed=1)
        sin = env.observer.feature_names().index("final_turn_sin")
        announced = {a: float(o[sin]) for a, o in obs.items()}
        first = {a: infos[a]["record"]["heading"] for a in obs}
        last = dict(first)
        expert = envs.expert_for(env)
        while env.agents:
            obs, _, _, _, infos = env.step(expert.label())
            last.update({a: i["record"]["heading"] for a, i in infos.items()})
        turned = {a: float(np.angle(np.exp(1j * (last[a] - first[a])))) for a in first}
        made = [a for a in first if abs(turned[a]) > 1.0 or abs(announced[a]) < 0.1]
        assert made, "no agent got through the crossing"
        assert any(abs(turned[a]) > 1.0 for a in made), "no agent turned: the sign is unchecked"
        for a in made:
            expected = 0.0 if abs(turned[a]) < 0.5 else float(np.sign(turned[a]))
            assert announced[a] == pytest.approx(expected, abs=1e-3), (a, turned[a])
    finally:
        env.close()


def test_junction_block_says_when_the_expert_stops_for_traffic():
    """On the intersection and the roundabout, whenever the expert's acceleration comes from a
    junction rule, the block says that rule's traffic conflicts (or, inside a crossing, that a
    path leader is there); far from any junction (merge) the block is zeros."""
    for name in ("intersection", "roundabout"):
        env = envs.make(envs.load_scenario(name, observation={"junction": True}), seed=0)
        try:
            names = env.observer.feature_names()
            at = {n: names.index(n) for n in ("yield_conflict", "crossing_conflict",
                                              "path_leader_present")}
            expert = envs.expert_for(env)
            decided, seen = 0, {flag: set() for flag in at}
            for seed in (1, 2):
                obs, _ = env.reset(seed=seed)
                while env.agents:
                    actions = expert.label()
                    for o in obs.values():
                        for flag, i in at.items():
                            seen[flag].add(float(o[i]))
                    for agent, rule in expert.rules(list(env.agents)).items():
                        flag = {"yield": "yield_conflict", "crossing": "crossing_conflict",
                                "in_crossing": "path_leader_present"}.get(rule[0])
                        if flag is not None:
                            assert obs[agent][at[flag]] == 1.0, (name, agent, rule)
                            decided += 1
                    obs, *_ = env.step(actions)
            assert decided > 0, name
            # a flag is not stuck: where it was raised, it was also clear elsewhere
            assert all(values <= {0.0, 1.0} and (1.0 not in values or 0.0 in values)
                       for values in seen.values()), (name, seen)
        finally:
            env.close()
    env = envs.make(envs.load_scenario("merge", observation={"junction": True}), seed=0)
    try:
        obs, _ = env.reset(seed=0)
        j = env.observer.feature_names().index("yield_ahead")
        assert not any(o[j:].any() for o in obs.values())
    finally:
        env.close()


def test_target_lane_block_shows_the_leader_the_expert_follows_on_the_lane_it_drives_for():
    """Near a road's end highway-env already drives for the next road's lane, and the expert also
    follows the leader found there (``target_lane_leader``), often a car on a lane that joins or
    crosses it: whenever that rule sets the acceleration (and MOBIL is not starting a change),
    the block reports a leader, and on some of those states one the own-lane slot does not."""
    for name in ("roundabout", "intersection"):
        env = envs.make(envs.load_scenario(name, observation={"target_lane": True,
                                                              "lane_neighbours": True}), seed=0)
        try:
            names = env.observer.feature_names()
            present, gap = names.index("target_leader_present"), names.index("target_leader_gap")
            own_present, own_gap = names.index("leader_present"), names.index("leader_gap")
            expert = envs.expert_for(env)
            followed = other_than_own = 0
            for seed in (1, 2, 3):
                obs, _ = env.reset(seed=seed)
                while env.agents:
                    actions = expert.label()
                    for agent, (accel_rule, lateral_rule) in expert.rules(
                            list(env.agents)).items():
                        if accel_rule == "target_lane_leader" and lateral_rule != "mobil":
                            o = obs[agent]
                            assert o[present] == 1.0, (name, agent)
                            followed += 1
                            other_than_own += (o[own_present] == 0.0
                                               or abs(o[own_gap] - o[gap]) > 1e-6)
                    obs, *_ = env.step(actions)
            assert followed > 0 and other_than_own > 0, (name, followed, other_than_own)
        finally:
            env.close()
    env = envs.make(envs.load_scenario("highway", observation={"target_lane": True}), seed=0)
    try:  # on a straight road with nobody changing lanes yet, nobody drives for another lane
        obs, _ = env.reset(seed=0)
        j = env.observer.feature_names().index("target_leader_present")
        assert not any(o[j] for o in obs.values())
    finally:
        env.close()
