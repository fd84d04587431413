"""The fast engine's compiled kernels against the highway-env functions they stand for, value by
value and bit for bit, on states of every highway-env scenario; and the Python path they fall
back to. ``test_fast_engine`` checks whole trajectories."""

from __future__ import annotations

import contextlib
import struct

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
