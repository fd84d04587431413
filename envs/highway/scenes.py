"""The four highway-env roads as scenes: which env class builds the road, where vehicles start, and
when a vehicle has arrived.

Each scene follows the vehicle placement of its highway-env env (``HighwayEnv._create_vehicles``,
``MergeEnv``/``MergeGenericEnv._make_vehicles``, ``RoundaboutEnv._make_vehicles``,
``IntersectionEnv._make_vehicles``), generalised to any number of agents and background vehicles.
All randomness comes from ``road.np_random`` (the env's seeded generator).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.utils import near_split
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

MakeVehicle = Callable[..., Vehicle]  # cls-like: (road, position, heading, speed) -> Vehicle


class RouteNetwork(RoadNetwork):
    """``RoadNetwork`` whose route prediction keeps lane ids valid on every road.

    ``RoadNetwork.position_heading_along_route`` carries the current lane id onto later roads of a
    route; when a two-lane roundabout ring leads to a one-lane exit that id does not exist there and
    ``RegulatedRoad.is_conflict_possible`` fails. Here the id is clipped to each road's lanes.
    """

    def position_heading_along_route(self, route, longitudinal, lateral, current_lane_index):
        def head(route_):
            _from, _to, _id = route_[0]
            if _id is None:
                _id = min(current_lane_index[2], len(self.graph[_from][_to]) - 1)
            return _from, _to, _id

        lane_index = head(route)
        while len(route) > 1 and longitudinal > self.get_lane(lane_index).length:
            longitudinal -= self.get_lane(lane_index).length
            route = route[1:]
            lane_index = head(route)
        lane = self.get_lane(lane_index)
        return lane.position(longitudinal, lateral), lane.heading_at(longitudinal)


class JoinedLanesRoad(Road):
    """``Road`` whose neighbour search follows the lanes that physically continue each other.

    highway-env (>= 1.12, ``neighbour_vehicles_connected_lanes``) also searches the next and
    previous lane segments, pairing them by lane id; where roads of different lane counts meet that
    pairs the wrong lanes (MergeEnv's ramp continues into the far highway lane, the highway's
    previous segment becomes the ramp). Here lane A continues into lane B when B is the lane of its
    road nearest to A's end and A the lane of its road nearest to B's start, within ``JOIN``.
    Links are computed once per road.
    """

    JOIN = 5.0  # [m]
    network_class: type[RoadNetwork] = RouteNetwork  # what Scene builds the network as

    def _links(self, lane_index) -> list:
        cache = self.__dict__.setdefault("_lane_links", {})
        if lane_index not in cache:
            cache[lane_index] = self._find_links(lane_index)
        return cache[lane_index]

    def _nearest(self, road: tuple[str, str], point: np.ndarray, at_end: bool):
        lanes = self.network.graph[road[0]][road[1]]
        dists = [np.linalg.norm(lane.position(lane.length if at_end else 0.0, 0.0) - point)
                 for lane in lanes]
        k = int(np.argmin(dists))
        return k, dists[k]

    def _find_links(self, lane_index) -> list:
        graph = self.network.graph
        _from, _to, _id = lane_index
        lane = self.network.get_lane(lane_index)
        start, end = lane.position(0.0, 0.0), lane.position(lane.length, 0.0)
        links = [(lane, 0.0)]
        for nxt in graph.get(_to, {}):
            k, d = self._nearest((_to, nxt), end, at_end=False)
            nxt_lane = graph[_to][nxt][k]
            if d <= self.JOIN and self._nearest((_from, _to), nxt_lane.position(0.0, 0.0),
                                                at_end=True)[0] == _id:
                links.append((nxt_lane, lane.length))
        for prev, tos in graph.items():
            if _from not in tos:
                continue
            k, d = self._nearest((prev, _from), start, at_end=True)
            prev_lane = tos[_from][k]
            prev_end = prev_lane.position(prev_lane.length, 0.0)
            if d <= self.JOIN and self._nearest((_from, _to), prev_end, at_end=False)[0] == _id:
                links.append((prev_lane, -prev_lane.length))
        return links

    def simulate(self, frames: int, dt: float) -> None:
        """``frames`` frames of ``act(); step(dt)``, as ``AbstractEnv._simulate`` runs them."""
        for _ in range(frames):
            self.act()
            self.step(dt)

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """As ``Road.neighbour_vehicles`` (front and rear on a lane), over the joined lanes."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        links = self._links(lane_index)
        s = links[0][0].local_coordinates(vehicle.position)[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v in self.vehicles + self.objects:
            if v is vehicle or isinstance(v, Landmark):
                continue
            for lane, offset in links:
                s_v, lat_v = lane.local_coordinates(v.position)
                if not lane.on_lane(v.position, s_v, lat_v, margin=1):
                    continue
                s_v += offset
                if s <= s_v and (s_front is None or s_v <= s_front):
                    s_front, v_front = s_v, v
                if s_v < s and (s_rear is None or s_v > s_rear):
                    s_rear, v_rear = s_v, v
                break
        return v_front, v_rear


class PriorityRoad(JoinedLanesRoad, RegulatedRoad):
    """``RegulatedRoad`` (conflicts resolved by lane priority, the vehicle behind yields) looking
    ``CONFLICT_HORIZON`` seconds ahead instead of 3: vehicles that start from a stop accelerate,
    which the constant-speed prediction of ``is_conflict_possible`` does not foresee."""

    CONFLICT_HORIZON = 5.0  # [s]

    @staticmethod
    def is_conflict_possible(v1: Vehicle, v2: Vehicle, horizon: float = CONFLICT_HORIZON,
                             step: float = 0.25) -> bool:
        return RegulatedRoad.is_conflict_possible(v1, v2, horizon, step)


class Scene:
    """One road type. ``populate`` returns (agents, background) already added to ``road``."""

    env_class: type[AbstractEnv]
    road_class: type[Road] = JoinedLanesRoad
    SPAWN_CLEARANCE = 15.0  # [m] as MergeGenericEnv / IntersectionEnv._spawn_vehicle
    EXIT_DISTANCE = 25.0  # [m] along the exit road, as IntersectionEnv.has_arrived

    def __init__(self, cfg: dict[str, Any], env: AbstractEnv):
        self.cfg = cfg
        self.env = env

    def build_road(self, road_class: type[Road]) -> Road:
        """The env's own road-making method builds the network; ``road_class`` holds it."""
        self.env._make_road()
        return self._wrap(self.env.road, road_class)

    def _wrap(self, made: Road, road_class: type[Road]) -> Road:
        # Positional: Road and RegulatedRoad name their third argument differently.
        network = road_class.network_class()
        network.graph = made.network.graph
        # Neighbours on the joined lane segments too: IDM sees leaders past a segment's end.
        road = road_class(network, None, made.objects, self.env.np_random, record_history=False,
                          neighbour_vehicles_connected_lanes=True)
        for obj in road.objects:
            obj.road = road
        limit = float(self.cfg["road"]["speed_limit"])
        for lane in road.network.lanes_list():
            lane.speed_limit = limit
        return road

    def populate(self, road: Road, n_agents: int, n_background: int, agent_cls: MakeVehicle,
                 background_cls: MakeVehicle) -> tuple[list[Vehicle], list[Vehicle]]:
        raise NotImplementedError

    def arrived(self, vehicle: Vehicle) -> bool:
        """Drove out of the map: past the end of a lane with no successor."""
        _from, _to, _ = vehicle.lane_index
        if self.env.road.network.graph.get(_to):
            return False
        return vehicle.lane_coordinates(vehicle.lane)[0] >= vehicle.lane.length

    def leaving(self, vehicle: Vehicle) -> bool:
        """A background vehicle about to leave the map (removed, as IntersectionEnv does)."""
        _from, _to, _ = vehicle.lane_index
        if self.env.road.network.graph.get(_to):
            return False
        s = vehicle.lane_coordinates(vehicle.lane)[0]
        return s >= vehicle.lane.length - 4 * vehicle.LENGTH

    @classmethod
    def _clear(cls, lane_index: tuple, s: float, taken: dict) -> bool:
        """No vehicle within ``SPAWN_CLEARANCE`` along ``lane_index`` (``taken``: positions)."""
        return all(abs(s - t) > cls.SPAWN_CLEARANCE for t in taken.setdefault(lane_index, []))


class HighwayScene(Scene):
    """``HighwayEnv``: straight multi-lane road, vehicles by ``Vehicle.create_random``."""

    env_class = HighwayEnv
    EGO_SPACING = 2  # HighwayEnv default "ego_spacing"

    def build_road(self, road_class: type[Road]) -> Road:
        self.env.config["lanes_count"] = int(self.cfg["road"]["lanes"])
        self.env._create_road()
        made = self.env.road
        if self.cfg["road"]["length"] is not None:
            made.network = RoadNetwork.straight_road_network(
                int(self.cfg["road"]["lanes"]), length=float(self.cfg["road"]["length"]))
        return self._wrap(made, road_class)

    def populate(self, road, n_agents, n_background, agent_cls, background_cls):
        density = float(self.cfg["traffic"]["density"])
        agents, background = [], []
        for others in near_split(n_background, num_bins=n_agents):
            agent = agent_cls.create_random(road, speed=25.0, spacing=self.EGO_SPACING)
            road.vehicles.append(agent)
            agents.append(agent)
            for _ in range(others):
                other = background_cls.create_random(road, spacing=1 / density)
                road.vehicles.append(other)
                background.append(other)
        return agents, background


class MergeScene(Scene):
    """``MergeEnv``: two-lane highway with an on-ramp ending at an obstacle.

    Agents alternate between the rightmost highway lane and the ramp (as MergeEnv's ego and merging
    vehicle); background vehicles take random clear spots, one in ``RAMP_EVERY`` on the ramp.
    """

    env_class = MergeEnv
    RAMP_EVERY = 8
    END_X = 370.0  # MergeEnv._is_terminated: the access ramp has been passed

    def populate(self, road, n_agents, n_background, agent_cls, background_cls):
        rng = road.np_random
        taken: dict = {}
        agents, background = [], []
        for i in range(n_agents):
            if i % 2 == 0:
                lane_index, s, speed = ("a", "b", 1), 30.0 + 60.0 * (i // 2), 30.0
            else:
                lane_index, s, speed = ("j", "k", 0), 110.0 - 60.0 * (i // 2), 20.0
            s += rng.uniform(-5.0, 5.0)
            agent = agent_cls.make_on_lane(road, lane_index, s, speed=speed)
            taken.setdefault(lane_index, []).append(s)
            road.vehicles.append(agent)
            agents.append(agent)
        for k in range(n_background):
            for _ in range(10):  # MergeGenericEnv: ten tries for a clear spot
                if k % self.RAMP_EVERY == self.RAMP_EVERY - 1:
                    lane_index, s = ("j", "k", 0), rng.uniform(0.0, 150.0)
                else:
                    lane_index, s = ("a", "b", int(rng.integers(2))), rng.uniform(0.0, 230.0)
                if self._clear(lane_index, s, taken):
                    speed = 30.0 + rng.uniform(-2.0, 2.0) if lane_index[0] == "a" else 20.0
                    other = background_cls.make_on_lane(road, lane_index, s, speed=speed)
                    taken[lane_index].append(s)
                    road.vehicles.append(other)
                    background.append(other)
                    break
        return agents, background

    def arrived(self, vehicle):
        return bool(vehicle.position[0] > self.END_X) or super().arrived(vehicle)


class RoundaboutScene(Scene):
    """``RoundaboutEnv``: two-lane roundabout with four entries and exits.

    Agents enter from the four entries in turn (RoundaboutEnv puts its ego 125 m along its entry at
    8 m/s; 100 m here, so that it has room to yield)
    and plan a route to a random other exit; background vehicles start on the ring or an entry with
    random exits. The road is a ``RegulatedRoad`` whose ring has priority over the entries, so
    entering vehicles yield (``RegulatedRoad.respect_priorities``); entries are limited to
    ``ENTRY_SPEED``.
    """

    env_class = RoundaboutEnv
    road_class = PriorityRoad
    CORNERS = ("s", "e", "n", "w")
    RING = ("se", "ex", "ee", "nx", "ne", "wx", "we", "sx")
    ENTRY_SPEED = 8.0  # [m/s] on the entries, RoundaboutEnv's ego speed; faster leaves the sine

    def build_road(self, road_class):
        road = super().build_road(road_class)
        for _from, tos in road.network.graph.items():
            entry = _from.endswith(("er", "es"))
            for lanes in tos.values():
                for lane in lanes:
                    lane.priority = 0 if entry else 1
                    if entry:
                        lane.speed_limit = min(lane.speed_limit, self.ENTRY_SPEED)
        return road

    def populate(self, road, n_agents, n_background, agent_cls, background_cls):
        rng = road.np_random
        limit = float(self.cfg["road"]["speed_limit"])
        agents, background = [], []
        for i in range(n_agents):
            corner = self.CORNERS[i % 4]
            lane_index = (f"{corner}er", f"{corner}es", 0)
            s = 100.0 - 30.0 * (i // 4) + rng.normal() * 2.0
            agent = agent_cls.make_on_lane(road, lane_index, s, speed=8.0)
            others = [c for c in self.CORNERS if c != corner]
            agent.plan_route_to(f"{others[int(rng.integers(3))]}xr")
            road.vehicles.append(agent)
            agents.append(agent)
        for k in range(n_background):
            for _ in range(10):
                if k % 2 == 0:
                    j = int(rng.integers(len(self.RING)))
                    lane_index = (self.RING[j], self.RING[(j + 1) % len(self.RING)],
                                  int(rng.integers(2)))
                else:
                    corner = self.CORNERS[int(rng.integers(4))]
                    lane_index = (f"{corner}er", f"{corner}es", 0)
                lane = road.network.get_lane(lane_index)
                s = rng.uniform(0.0, lane.length)
                position = lane.position(s, 0.0)
                if all(np.linalg.norm(v.position - position) > self.SPAWN_CLEARANCE
                       for v in road.vehicles):
                    other = background_cls.make_on_lane(road, lane_index, s,
                                                        speed=rng.uniform(0.6, 0.9) * limit)
                    other.plan_route_to(f"{self.CORNERS[int(rng.integers(4))]}xr")
                    road.vehicles.append(other)
                    background.append(other)
                    break
        return agents, background

    def arrived(self, vehicle):
        """On an exit road (ending in a sink node) and ``EXIT_DISTANCE`` along it."""
        _from, _to, _ = vehicle.lane_index
        if self.env.road.network.graph.get(_to):
            return False
        return vehicle.lane_coordinates(vehicle.lane)[0] >= self.EXIT_DISTANCE


class IntersectionScene(Scene):
    """``IntersectionEnv``: unsignalised four-way crossing on a ``RegulatedRoad`` (priorities).

    Background vehicles are spawned along the approaches as ``IntersectionEnv._spawn_vehicle`` does
    and the scene is warmed up for 3 s; then agents start on the approaches (60 m in, at the speed
    limit) with a route to another corner, and background vehicles within 20 m of them are removed
    to prevent early collisions, as in ``IntersectionEnv._make_vehicles``.
    """

    env_class = IntersectionEnv
    road_class = PriorityRoad
    WARMUP = 3.0  # [s]

    def populate(self, road, n_agents, n_background, agent_cls, background_cls):
        rng = road.np_random
        dt = float(self.cfg["timing"]["sim_step"])
        background = []
        for t in range(n_background):
            longitudinal = np.linspace(0, 80, max(n_background, 2))[t]
            for _ in range(10):
                route = rng.choice(range(4), size=2, replace=False)
                other = background_cls.make_on_lane(
                    road, (f"o{route[0]}", f"ir{route[0]}", 0),
                    longitudinal=longitudinal + 5.0 + rng.normal(), speed=8.0 + rng.normal())
                if all(np.linalg.norm(v.position - other.position) >= self.SPAWN_CLEARANCE
                       for v in road.vehicles):
                    other.plan_route_to(f"o{route[1]}")
                    road.vehicles.append(other)
                    background.append(other)
                    break
        road.simulate(int(round(self.WARMUP / dt)), dt)
        agents = []
        for i in range(n_agents):
            corner = i % 4
            lane_index = (f"o{corner}", f"ir{corner}", 0)
            lane = road.network.get_lane(lane_index)
            s = 60.0 - 25.0 * (i // 4) + 5.0 * rng.normal(1.0)
            agent = agent_cls(road, lane.position(s, 0.0), heading=lane.heading_at(s),
                              speed=lane.speed_limit)
            agent.plan_route_to(f"o{(corner + int(rng.integers(1, 4))) % 4}")
            road.vehicles.append(agent)
            agents.append(agent)
            for v in list(road.vehicles):
                if v in background and np.linalg.norm(v.position - agent.position) < 20:
                    road.vehicles.remove(v)
                    background.remove(v)
        return agents, background

    def arrived(self, vehicle):
        return bool(self.env.has_arrived(vehicle, self.EXIT_DISTANCE)) or super().arrived(vehicle)

    def leaving(self, vehicle):
        """IntersectionEnv._clear_vehicles: on an exit lane, within 4 lengths of its end."""
        _from, _to, _ = vehicle.lane_index
        s = vehicle.lane_coordinates(vehicle.lane)[0]
        return ("il" in _from and "o" in _to
                and s >= vehicle.lane.length - 4 * vehicle.LENGTH) or vehicle.route is None


SCENES: dict[str, type[Scene]] = {"highway": HighwayScene, "merge": MergeScene,
                                  "roundabout": RoundaboutScene,
                                  "intersection": IntersectionScene}
