"""The SUMO backend end to end: PettingZoo conformance, seeding, the expert, failure, caching.

libsumo allows one simulation per process, so every test closes its env; xdist (``-n 2``) runs
tests in separate processes, never two simulations in one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from roadmimic import envs
from roadmimic.envs.sumo import SumoBackend, raw_benchmark
from roadmimic.envs.sumo.network import build_network

SCENARIOS = ("ring", "onramp", "grid")


def short(name: str, horizon: float = 15.0, **overrides) -> envs.RoadmimicEnv:
    return envs.make(name, timing={"horizon": horizon}, **overrides)


@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_api(name):
    env = short(name, horizon=10.0)
    try:
        parallel_api_test(env, num_cycles=40)
    finally:
        env.close()


def rollout(env: envs.RoadmimicEnv, seed: int, steps: int = 30) -> list:
    """Everything the env returns for seeded random actions."""
    out = []
    obs, infos = env.reset(seed=seed)
    out.append((obs, infos))
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: rng.integers(env.action_space(a).nvec) for a in env.agents}
        out.append(env.step(actions))
    return out


def same(a, b) -> bool:
    """Exact equality of nested env outputs, types included."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(same, a, b))
    if isinstance(a, np.ndarray | float):
        return np.array_equal(a, b) and np.asarray(a).dtype == np.asarray(b).dtype
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("name", SCENARIOS)
def test_seed_determinism(name):
    """pettingzoo's parallel_seed_test, sequentially: two simultaneous envs are impossible."""
    runs = []
    for seed in (3, 3, 4):
        env = short(name)
        try:
            runs.append(rollout(env, seed))
        finally:
            env.close()
    assert same(runs[0], runs[1])
    assert not same(runs[0], runs[2])


@pytest.mark.parametrize("name", SCENARIOS)
def test_expert_relabel_consistency(name):
    """Replaying the expert's own actions from the same seed, the expert labels them again."""
    env = short(name, horizon=40.0)
    try:
        expert = envs.expert_for(env)
        env.reset(seed=11)
        recorded = []
        while env.agents:
            actions = expert.label()
            recorded.append(actions)
            env.step(actions)
        env.reset(seed=11)
        agree = total = 0
        for actions in recorded:
            labels = expert.label()
            assert set(labels) == set(actions)
            agree += sum(np.array_equal(labels[a], actions[a]) for a in actions)
            total += len(actions)
            env.step(actions)
    finally:
        env.close()
    assert total > 0
    assert agree / total >= 0.99, f"{agree}/{total}"


@pytest.mark.parametrize("name", SCENARIOS)
def test_expert_is_collision_free(name):
    env = short(name, horizon=60.0)
    try:
        expert = envs.expert_for(env)
        ends = []
        for seed in (0, 1, 2):
            env.reset(seed=seed)
            while env.agents:
                _, _, term, _, infos = env.step(expert.label())
                ends += [infos[a]["end"] for a in term if term[a]]
                assert not any(i["record"]["collided"] for i in infos.values())
    finally:
        env.close()
    assert "collision" not in ends


def test_expert_queries_do_not_change_the_simulation():
    records = []
    for query in (False, True):
        env = short("onramp", horizon=10.0)
        try:
            env.reset(seed=5)
            expert = envs.expert_for(env)
            trace = []
            while env.agents:
                if query:
                    expert.label()
                _, _, _, _, infos = env.step({a: env.codec.constant_velocity()
                                              for a in env.agents})
                trace.append({a: i["record"] for a, i in infos.items()})
            records.append(trace)
        finally:
            env.close()
    assert same(records[0], records[1])


def test_stop_and_go_waves_emerge_on_the_ring():
    """Dawdling Krauss drivers (sigma) turn the ring's uniform start into waves: every vehicle
    keeps changing speed, over a wide range."""
    import libsumo

    env = short("ring", horizon=90.0)
    try:
        expert = envs.expert_for(env)
        env.reset(seed=0)
        speeds = []
        while env.agents:
            env.step(expert.label())
            speeds.append([r[libsumo.VAR_SPEED] for r in env.backend._results.values()])
    finally:
        env.close()
    later = np.array(speeds)[60:]  # after 30 s
    assert later.std(axis=0).mean() > 0.6
    assert later.min() < 1.5 and later.max() > 5.0


def test_bad_learner_really_collides():
    """Full throttle on the ring: SUMO's safety is off for agents, so they crash."""
    env = short("ring", horizon=60.0)
    try:
        env.reset(seed=0)
        full = np.array([env.action_space("agent_0").nvec[0] - 1, 1])
        ends, penalised = [], False
        while env.agents:
            _, rewards, term, _, infos = env.step({a: full for a in env.agents})
            for a in term:
                if term[a]:
                    ends.append(infos[a]["end"])
                    penalised |= infos[a]["record"]["collided"] and rewards[a] < 0
    finally:
        env.close()
    assert "collision" in ends
    assert penalised


def test_records_are_kinematic_and_in_frame():
    env = short("onramp", horizon=5.0)
    try:
        _, infos = env.reset(seed=2)
        rec = next(iter(infos.values()))["record"]
        assert set(rec) == set(envs.KINEMATIC_FIELDS)
        assert rec["off_road"] is False
        # the freeway runs along +x with its lanes at y < 0 (right of the left border)
        assert abs(np.cos(rec["heading"])) > 0.9 and rec["y"] < 0
        for _ in range(4):
            _, _, _, _, infos = env.step({a: env.codec.constant_velocity() for a in env.agents})
        for info in infos.values():
            r = info["record"]
            if r["leader_id"]:
                assert r["gap"] > 0
            else:
                assert np.isinf(r["gap"])
    finally:
        env.close()


def test_lane_change_commands_are_executed_and_impossible_ones_ignored():
    env = short("onramp", horizon=15.0)
    try:
        env.reset(seed=0)
        left = env.codec.encode((0.0, 1))
        done = tried = ignored = 0
        while env.agents:
            snap = env.backend.snapshot()
            expect = {}
            for a in env.agents:
                sid = env.sim_id(a)
                # a left lane that exists is reached within the policy step; a missing one is
                # ignored (the vehicle stays in its lane)
                expect[a] = (snap.records[sid]["lane_index"] + snap.side_lanes[sid][0],
                             snap.side_lanes[sid][0])
            _, _, term, _, infos = env.step({a: left for a in env.agents})
            for a, (idx, exists) in expect.items():
                if not term[a]:
                    got = infos[a]["record"]["lane_index"]
                    tried += exists
                    done += exists and got == idx
                    ignored += not exists and got == idx
    finally:
        env.close()
    assert tried > 0 and done == tried
    assert ignored > 0


def test_the_test_run_builds_networks_in_its_own_temporaries(tmp_path_factory):
    """tests/conftest.py points the cache into this run's temporaries, so a test run leaves
    nothing in ~/.cache (docs/architecture.md, no litter)."""
    from roadmimic.envs.sumo.network import cache_root

    assert cache_root().is_relative_to(tmp_path_factory.getbasetemp())


def test_network_cache_reuses_and_rebuilds(tmp_path, monkeypatch):
    monkeypatch.setenv("ROADMIMIC_CACHE", str(tmp_path))
    road = envs.load_scenario("ring").config()["road"]
    first = build_network(road)
    stamp = first.net_file.stat().st_mtime_ns
    again = build_network(dict(road))
    assert again.net_file == first.net_file
    assert again.net_file.stat().st_mtime_ns == stamp  # not rebuilt
    other = build_network({**road, "length": road["length"] + 40})
    assert other.net_file != first.net_file and other.net_file.exists()
    assert str(tmp_path) in str(first.net_file)


def test_second_simulation_in_one_process_is_refused():
    env = short("ring")
    try:
        env.reset(seed=0)
        scenario = envs.load_scenario("ring")
        with pytest.raises(RuntimeError, match="one simulation per process"):
            SumoBackend(scenario.config(), scenario)
        # the raw reference moves itself to a fresh process instead
        raw = raw_benchmark(scenario.config(), scenario, steps=2, seed=0)
        assert raw["agent_steps"] == 2 * scenario.config()["controlled"]["count"]
    finally:
        env.close()
    # an env that is built but never reset holds nothing: another one may run meanwhile
    idle = short("ring")
    env = short("ring")  # after closing, a new one may start
    try:
        env.reset(seed=0)
        assert env.agents
    finally:
        env.close()
        idle.close()


def test_render_and_raw_benchmark():
    env = short("grid", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert frame.std() > 0
    finally:
        env.close()
    scenario = envs.load_scenario("ring")
    raw = raw_benchmark(scenario.config(), scenario, steps=20, seed=0)
    assert raw["agent_steps"] == 20 * scenario.config()["controlled"]["count"]
    assert raw["seconds"] > 0


def test_an_env_nobody_closed_removes_its_working_files_at_exit(tmp_path):
    """SUMO's routes and the like go to a scratch directory; a script that never closes its env
    leaves nothing there when it exits."""
    import os
    import subprocess
    import sys

    from roadmimic.core.outputs import SCRATCH_ENV

    script = ("from roadmimic import envs\nenv = envs.make('ring')\nenv.reset(seed=0)\n"
              "print(env.backend._tmp, len(list(env.backend._tmp.iterdir())))\n")
    ran = subprocess.run([sys.executable, "-c", script], check=True, timeout=300,
                         env={**os.environ, SCRATCH_ENV: str(tmp_path)}, capture_output=True,
                         text=True)
    where, files = ran.stdout.split()
    assert tmp_path in Path(where).parents and int(files) > 0  # it did write there
    assert list(tmp_path.iterdir()) == []
