"""The fast highway-env engine: the default, bit-identical to stock, and harmless to stock
highway-env in the same process. The full identity run (20 seeds x 200 steps per scenario and
policy) is ``roadmimic perf identity``; here a short version of it."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from roadmimic import envs
from roadmimic.bench.cli import main
from roadmimic.envs.highway import HighwayBackend, kernels
from roadmimic.envs.highway import fast as fast_engine
from roadmimic.envs.highway.identity import identity
from roadmimic.envs.highway.scenes import JoinedLanesRoad
from roadmimic.envs.scenario import resolve_path

SCENARIOS = ("highway", "merge", "roundabout", "intersection")


def test_fast_is_the_default_and_stock_is_the_plain_backend():
    assert envs.load_scenario("highway").config()["engine"] == "fast"
    assert type(envs.make("highway").backend) is fast_engine.FastHighwayBackend
    stock = envs.make("highway", engine="stock").backend
    assert type(stock) is HighwayBackend and stock.agent_class is HighwayBackend.agent_class
    # the engine changes speed, not results: datasets made with either match the scenario hash
    assert envs.load_scenario("merge", engine="stock").hash == envs.load_scenario("merge").hash


def test_engine_is_a_highway_env_field():
    with pytest.raises(envs.ScenarioError, match="engine: not used by the sumo backend"):
        envs.load_scenario("ring", engine="fast")
    with pytest.raises(envs.ScenarioError, match="engine: 'turbo' is not one of fast, stock"):
        envs.load_scenario("highway", engine="turbo")


@pytest.mark.parametrize("policy", ["expert", "random"])
@pytest.mark.parametrize("name", SCENARIOS)
def test_fast_engine_is_bit_identical_to_stock(name, policy):
    result = identity(name, policy=policy, seeds=2, steps=40)
    assert result["policy_steps"] == 80 and result["agent_steps"] > 0
    assert result["identical"], result["mismatch"]


@pytest.mark.parametrize("name", ["intersection"])
def test_the_target_lane_block_is_identical_on_both_engines(name, tmp_path):
    """An option off by default is outside the identity runs above (``roundabout`` has it on):
    with ``target_lane`` on, the observations (and all else) of the two engines still agree bit
    for bit."""
    text = resolve_path(name).read_text()
    file = tmp_path / f"{name}.yaml"
    file.write_text(text.replace("observation:\n", "observation:\n  target_lane: true\n", 1))
    assert envs.load_scenario(file).config("train")["observation"]["target_lane"]
    result = identity(str(file), policy="expert", seeds=2, steps=40)
    assert result["agent_steps"] > 0 and result["identical"], result["mismatch"]


def test_identity_check_reports_the_first_difference(monkeypatch, capsys):
    # a fast engine whose background drivers are off by 1e-9 m/s^2 is caught at the first step
    exact = kernels.act

    def off(lanes, cars, n, *args):
        exact(lanes, cars, n, *args)
        acc = cars["acceleration"]
        acc[:n] = np.where(cars["kind"][:n] == kernels.BACKGROUND, acc[:n] + 1e-9, acc[:n])

    monkeypatch.setattr(kernels, "act", off)
    result = identity("merge", policy="expert", seeds=1, steps=3)
    assert not result["identical"]
    assert result["mismatch"]["field"] == "vehicles" and result["mismatch"]["step"] == 1
    assert main(["perf", "identity", "merge", "--seeds", "1", "--steps", "3",
                 "--policy", "random"]) == 1
    assert "DIFFERENT at seed 0 step 1: vehicles [bg" in capsys.readouterr().out


def test_neighbour_buckets_follow_changes_of_the_vehicle_list():
    env = envs.make("merge")
    env.reset(seed=4)
    road = env.backend.road

    def agree() -> None:
        for v in road.vehicles:
            for lane_index in [v.lane_index, *road.network.side_lanes(v.lane_index)]:
                assert (road.neighbour_vehicles(v, lane_index)
                        == JoinedLanesRoad.neighbour_vehicles(road, v, lane_index))

    agree()
    gone = road.vehicles[3]
    road.vehicles.remove(gone)  # in place, no move in between
    agree()
    road.vehicles.insert(0, gone)
    agree()
    road.vehicles = road.vehicles[::-1]
    agree()


PROBE = textwrap.dedent("""
    import json, sys
    import gymnasium, highway_env  # noqa: F401  (registers highway-v0)
    from roadmimic import envs

    def stock_highway_env():
        env = gymnasium.make("highway-v0", config={"vehicles_count": 20})
        obs, _ = env.reset(seed=3)
        out = [obs.tolist()]
        for _ in range(4):
            obs, reward, *_ = env.step(1)
            out.append([obs.tolist(), float(reward)])
        return out

    def our_stock_engine():
        env = envs.make("merge", engine="stock", timing={"horizon": 3})
        expert = envs.expert_for(env)
        env.reset(seed=1)
        out = []
        while env.agents:
            _, _, _, _, infos = env.step(expert.label())
            out.append({a: i["record"] for a, i in infos.items()})
        return out

    from highway_env.road import lane, regulation, road
    from highway_env.vehicle import behavior, controller, kinematics, objects
    classes = [cls for module in (lane, regulation, road, behavior, controller, kinematics, objects)
               for cls in vars(module).values()
               if isinstance(cls, type) and cls.__module__ == module.__name__]
    attributes = [dict(vars(cls)) for cls in classes]
    before = (stock_highway_env(), our_stock_engine())
    for name in ("highway", "roundabout"):  # the fast engine runs in this process
        env = envs.make(name, timing={"horizon": 2})
        expert = envs.expert_for(env)
        env.reset(seed=0)
        while env.agents:
            env.step(expert.label())
    after = (stock_highway_env(), our_stock_engine())
    changed = [cls.__name__ for cls, attrs in zip(classes, attributes) if dict(vars(cls)) != attrs]
    print(json.dumps({"same": before == after, "changed": changed}))
""")


def test_stock_highway_env_is_unaffected_by_a_fast_env():
    """In a fresh process: highway-env's own highway-v0 and our stock engine give the same results
    before and after fast envs ran, and no highway-env class was changed."""
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip().splitlines()[-1] == '{"same": true, "changed": []}'


def test_perf_env_compares_the_engines_over_interleaved_repeats(capsys):
    assert main(["perf", "env", "merge", "--compare-stock", "--repeats", "3", "--steps", "4",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["engine"] == "fast" and result["repeats"] == 3 and len(result["runs"]) == 3
    assert result["speedup"] == sorted(r["speedup"] for r in result["runs"])[1]  # the median
    for run in result["runs"]:  # the wrapper against the fast engine's raw step and stock's
        assert run["ratio"] == run["raw_agent_steps_per_s"] / run["wrapper_agent_steps_per_s"]
        assert run["ratio_stock_raw"] == (run["raw_stock_agent_steps_per_s"]
                                          / run["wrapper_agent_steps_per_s"])
        assert run["speedup"] == run["fast_agent_steps_per_s"] / run["stock_agent_steps_per_s"]
    assert result["warmup_s"] > 0
    assert main(["perf", "env", "merge", "--repeats", "2", "--steps", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("merge median of 2: wrapper ")
    assert [line.split(":")[0] for line in lines[1:3]] == ["merge run 1", "merge run 2"]
    assert main(["perf", "env", "merge", "--repeats", "0"]) == 2


@pytest.mark.parametrize("name,frames", [("roundabout", 400), ("merge", 400), ("highway", 100)])
def test_roads_stepped_alone_stay_identical_for_long(name, frames):
    """No env around the roads: vehicles drive off the ends of the map, crash and stay, priority
    rules keep running; every frame, every vehicle equal bit for bit."""
    roads = {}
    for engine in ("fast", "stock"):
        env = envs.make(name, engine=engine)
        env.reset(seed=1)
        env.step(envs.expert_for(env).label())  # agents keep this command from now on
        roads[engine] = env.backend.road

    def state(road):
        return [(v.position.tobytes(), struct.pack("<2d", v.heading, v.speed), v.lane_index,
                 v.target_lane_index, v.crashed) for v in road.vehicles]

    for frame in range(frames):
        for road in roads.values():
            road.simulate(1, 0.1)
        assert state(roads["fast"]) == state(roads["stock"]), f"frame {frame}"
    assert roads["fast"].fresh_traffic() is not None  # the kernels ran
