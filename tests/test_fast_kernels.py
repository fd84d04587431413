"""The fast engine's compiled kernels against the highway-env functions they stand for, value by
value and bit for bit, on states of every highway-env scenario; and the Python path they fall
back to. ``test_fast_engine`` checks whole trajectories."""

from __future__ import annotations

import contextlib
import re
import struct
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pytest
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle

from roadmimic import envs
from roadmimic.envs.highway import kernels as K
from roadmimic.envs.highway import traffic as traffic_module
from roadmimic.envs.highway.fast import FastRoad
from roadmimic.envs.highway.identity import identity
from roadmimic.envs.highway.scenes import JoinedLanesRoad, PriorityRoad

SCENARIOS = ("highway", "merge", "roundabout", "intersection")
ROOT = Path(__file__).resolve().parent.parent


def _bits(x) -> bytes:
    return struct.pack("<d", float(x))


def _states(name: str, steps: int = 12, seed: int = 3):
    """(env, traffic) after each of ``steps`` expert steps, the arrays fresh."""
    env = envs.make(name)
    expert = envs.expert_for(env)
    env.reset(seed=seed)
    for _ in range(steps):
        if not env.agents:
            env.reset()
        env.step(expert.label())
        traffic = env.backend.road.fresh_traffic()
        assert traffic is not None, "the fast engine runs on its kernels"
        yield env, traffic


def test_the_kernels_reproduce_numpy_on_this_machine():
    assert traffic_module.calibrated()


@pytest.mark.parametrize("name", SCENARIOS)
def test_lane_coordinates_and_closest_lanes(name):
    for env, traffic in _states(name):
        network = env.backend.road.network
        for i, v in enumerate(traffic.vehicles):
            for k, lane in enumerate(traffic.lane_objects):
                s, r = lane.local_coordinates(v.position)
                assert (_bits(traffic.cs[i, k]), _bits(traffic.cl[i, k])) == (_bits(s), _bits(r))
            # the stock search, not the network's own (which runs on the kernels' lane table)
            assert v.lane_index == RoadNetwork.get_closest_lane_index(network, v.position,
                                                                      v.heading)


@contextlib.contextmanager
def _stock(monkeypatch, road):
    """highway-env's own code in the block: the kernels' arrays look stale to every vehicle
    (``FastRoad.fresh_traffic``), and no value memoised from them is read."""
    with monkeypatch.context() as patch:
        patch.setattr(FastRoad, "fresh_traffic", lambda self: None)
        for v in road.vehicles:
            v._memo.clear()
        yield
    for v in road.vehicles:
        v._memo.clear()


@pytest.mark.parametrize("name", SCENARIOS)
def test_neighbours_and_idm_accelerations(name, monkeypatch):
    for env, traffic in _states(name):
        road = env.backend.road
        powers = traffic.idm_powers()
        vehicles = traffic.vehicles
        for i, v in enumerate(vehicles):
            lanes = {v.lane_index, v.target_lane_index, *road.network.side_lanes(v.lane_index)}
            with _stock(monkeypatch, road):
                neighbours = {lane: JoinedLanesRoad.neighbour_vehicles(road, v, lane)
                              for lane in lanes}
                front, rear = neighbours[v.lane_index]
                pairs = [(ego, other) for ego, other in ((v, front), (rear, v), (v, None))
                         if ego is not None]
                accelerations = [IDMVehicle.acceleration(v, ego, other) for ego, other in pairs]
                sides = (road.network.side_lanes(v.lane_index)
                         if v.lane_index == v.target_lane_index else [])  # as MOBIL calls it
                changes = {lane: bool(IDMVehicle.mobil(v, lane)) for lane in sides}
            for lane_index, expected in neighbours.items():
                assert traffic.neighbours(v, lane_index) == expected
            rows = traffic.rows
            for (ego, other), expected in zip(pairs, accelerations):
                got = K.acceleration(traffic.lanes, traffic.cars, traffic.cs, powers, i,
                                     rows[id(ego)], rows[id(other)] if other is not None else -1)
                assert _bits(got) == _bits(expected)
            for lane_index, expected in changes.items():
                got = K.mobil(traffic.lanes, traffic.cars, traffic.cs, traffic.cl,
                              traffic.links, powers, i, traffic.row[lane_index])
                assert got == expected


@pytest.mark.parametrize("name", ["roundabout", "intersection"])
def test_conflict_predictions(name, monkeypatch):
    for env, traffic in _states(name):
        conflicts = traffic.conflicts(PriorityRoad.CONFLICT_HORIZON, 0.25)
        times = np.arange(0.25, PriorityRoad.CONFLICT_HORIZON, 0.25)
        vehicles = traffic.vehicles
        for i, v in enumerate(vehicles):
            with _stock(monkeypatch, env.backend.road):
                positions, headings = ControlledVehicle.predict_trajectory_constant_speed(v,
                                                                                         times)
                possible = [bool(RegulatedRoad.is_conflict_possible(
                    v, other, PriorityRoad.CONFLICT_HORIZON)) for other in vehicles[i + 1:]]
            assert np.array(positions)[:, 0].tobytes() == conflicts.px[i].tobytes()
            assert np.array(positions)[:, 1].tobytes() == conflicts.py[i].tobytes()
            assert np.array(headings, dtype=float).tobytes() == conflicts.ph[i].tobytes()
            for other, expected in zip(vehicles[i + 1:], possible):
                assert bool(conflicts.possible(v, other)) == expected


@pytest.mark.parametrize("name", ["highway", "roundabout", "intersection"])
def test_lane_neighbours_block(name, monkeypatch):
    # the observation block from the kernels (kernels.lane_neighbours), bit for bit the Python one
    from roadmimic.envs.highway import features

    checked = present = crossing = 0
    for env, traffic in _states(name, steps=20):
        for v in traffic.vehicles:
            got = traffic.lane_neighbours(v)
            if got is None:  # an other on a sine lane: Python's
                continue
            with monkeypatch.context() as m:  # the block without the kernels' answer
                m.setattr(type(env.backend.road), "lane_neighbours", lambda self, vehicle: None)
                expected = features.lane_neighbours(v)
            assert [_bits(x) for x in got] == [_bits(x) for x in expected]
            checked += 1
            present += sum(got[0::4])
            crossing += sum(x != 0.0 for x in got[3::4])
    assert checked > 20 and present > checked / 2 and crossing > 0, (checked, present, crossing)


@pytest.mark.parametrize("name", ["roundabout", "intersection"])
def test_conflict_tests_between_frames(name):
    # the expert's and the junction block's tests (pairs in both orders, and the expert's probe:
    # a copy at another speed) run the kernels' filter (kernels.pair_candidates) before the exact
    # test; the answers are highway-env's
    import copy

    answers = {True: 0, False: 0}
    for env, _ in _states(name, steps=20):
        road, vehicles = env.backend.road, env.backend.road.vehicles
        for v in vehicles:
            probe = copy.copy(v)
            probe.speed = max(v.speed, 0.5 * getattr(v, "desired_speed", v.speed))
            for first in (v, probe):
                for other in vehicles:
                    if other is v:
                        continue
                    for a, b in ((first, other), (other, first)):
                        expected = bool(RegulatedRoad.is_conflict_possible(
                            a, b, PriorityRoad.CONFLICT_HORIZON))
                        assert bool(road.is_conflict_possible(a, b)) == expected
                        answers[expected] += 1
    assert answers[True] > 0 and answers[False] > 0, answers


@pytest.mark.parametrize("name", ["merge", "roundabout"])
def test_without_the_kernels_the_python_engine_is_identical_too(name, monkeypatch):
    # a machine whose numpy the kernels do not reproduce (calibrated() false) runs in Python
    monkeypatch.setattr(traffic_module, "calibrated", lambda: False)
    env = envs.make(name)
    env.reset(seed=0)
    assert env.backend.road._traffic() is None
    result = identity(name, policy="expert", seeds=1, steps=30)
    assert result["identical"], result["mismatch"]


@pytest.fixture
def fresh_refusal():
    """``traffic.refusal`` computed anew in the test, and again after it."""
    traffic_module.refusal.cache_clear()
    yield
    traffic_module.refusal.cache_clear()


def test_the_kernels_run_on_the_highway_env_that_pyproject_pins(fresh_refusal):
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert [d for d in deps if d.startswith("highway-env")] == [
        "highway-env" + traffic_module.HIGHWAY_ENV_CHECKED]
    assert traffic_module.checked_version(traffic_module.highway_env_version())
    assert traffic_module.refusal() is None and traffic_module.calibrated()


@pytest.mark.parametrize("version,checked", [
    ("1.12.2", True), ("1.12.3", True), ("1.12.10", True), ("1.12.1", False), ("1.11", False),
    ("1.13", False), ("1.13.0", False), ("2.0", False), ("1.12.3rc1", False),
    ("1.12.2+local", False), ("1.12.2.dev0", False), ("unknown", False), ("", False)])
def test_the_checked_range_of_highway_env_versions(version, checked):
    assert traffic_module.checked_version(version) is checked


@pytest.mark.parametrize("version", ["1.13.0", "1.11", "1.12.3rc1"])
def test_an_unchecked_highway_env_runs_the_identical_python_engine(version, monkeypatch,
                                                                   fresh_refusal):
    import highway_env

    monkeypatch.setattr(highway_env, "__version__", version)
    reason = f"highway-env {version} is not a version the kernels were checked against"
    with pytest.warns(RuntimeWarning, match=f"runs in Python, not on its kernels: {re.escape(reason)}"):
        env = envs.make("merge")
        env.reset(seed=0)
    assert traffic_module.refusal().startswith(reason) and not traffic_module.calibrated()
    assert env.backend.road._traffic() is None  # no kernels: the Python engine steps the road
    env.step(envs.expert_for(env).label())
    assert env.backend.road.fresh_traffic() is None
    env.close()
    if version == "1.13.0":
        result = identity("merge", policy="expert", seeds=1, steps=20)
        assert result["identical"], result["mismatch"]


def test_every_kernel_is_cached_against_all_the_kernel_files():
    dispatchers = [v for m in K.MODULES for v in vars(m).values() if hasattr(v, "py_func")
                   and v.py_func.__module__ == m.__name__]
    assert len(dispatchers) > 40 and K.share_cache_stamp() == len(dispatchers)
    digest = K.sources_digest()
    assert all(d._cache._cache_file._source_stamp[-1] == digest for d in dispatchers)


STALE_PROBE = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[1])
    import callee, caller
    from roadmimic.envs.highway import kernels
    assert kernels.share_cache_stamp((callee, caller)) == 2
    print(caller.g())
""")


def test_an_edited_kernel_file_recompiles_the_kernels_that_call_it(tmp_path):
    # numba checks a kernel's own file only; the caller's compiled code holds the callee
    def callee(value: int) -> None:
        (tmp_path / "callee.py").write_text(
            f"from numba import njit\n\n@njit(cache=True)\ndef f():\n    return {value}\n")

    def run() -> str:
        return subprocess.run([sys.executable, "-c", STALE_PROBE, str(tmp_path)],
                              capture_output=True, text=True, check=True).stdout.split()[-1]

    callee(1)
    (tmp_path / "caller.py").write_text("from callee import f\nfrom numba import njit\n\n"
                                        "@njit(cache=True)\ndef g():\n    return f()\n")
    assert run() == "1"
    assert list((tmp_path / "__pycache__").glob("caller.g-*.nbi"))  # g is cached
    callee(2)  # caller.py untouched
    assert run() == "2"
