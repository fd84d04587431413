"""The fast highway-env engine: the stock backend's roads and vehicles, computing the same numbers
with less work. Selected by the scenario field ``engine: fast`` (the default; ``stock`` is
``HighwayBackend`` as it is).

Every lever keeps trajectories bit-identical to the stock engine: it either *memoises* a pure
function of state that does not change between two moves (calling highway-env's own function once
instead of many times), *skips* work whose outcome is known without changing any value (a
conservative filter before the exact test, with a margin far above rounding error), or replaces a
numpy call on one number by comparisons that give the same value (``_clip``). Floating-point
arithmetic that results depend on is highway-env's own, on the same inputs in the same order. The
levers, each documented where defined:

- lane coordinates memoised per vehicle until it moves (``FastVehicle.lane_coordinates``), filled
  by the closest-lane search the move itself does (``FastVehicle.on_state_update``);
- neighbour search over per-lane buckets built once per move of the traffic
  (``FastRoad.neighbour_vehicles``) instead of every vehicle scanning every vehicle;
- a broad phase before highway-env's collision test (``FastRoad.step``);
- constant-speed predictions memoised per vehicle state and a vectorised pre-check before the
  exact conflict test of ``RegulatedRoad`` (``FastPriorityRoad.is_conflict_possible``).

Nothing in highway-env is patched: the fast classes subclass ours and are injected through
``HighwayBackend``'s ``agent_class``, ``background_class`` and ``road_class``. The memos assume
what highway-env's simulation loop guarantees: a vehicle's position, heading and lane change only in
its ``step`` (``road.step``), and vehicles join or leave only through ``road.vehicles``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from envs.highway.backend import HighwayBackend
from envs.highway.scenes import JoinedLanesRoad, PriorityRoad
from envs.highway.vehicles import BackgroundVehicle, CommandVehicle

# A pair is handed to the exact test unless it is this much farther apart than the test's own
# threshold: rounding in a distance of a few km is ~1e-12 m, so the filter is conservative.
MARGIN = 1e-6  # [m]


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one number (``lo <= hi``): comparisons only, so the same value, NaN too."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


def _coordinates(obj: Any, lane: AbstractLane) -> tuple[float, float]:
    """``lane.local_coordinates(obj.position)``, memoised for our vehicles."""
    if isinstance(obj, FastVehicle):
        return obj.lane_coordinates(lane)
    return lane.local_coordinates(obj.position)


class FastVehicle:
    """Mixin for our vehicle classes (before them in the MRO): the same behaviour, less work.

    ``_memo`` holds, for the current position, lane coordinates (by lane) and constant-speed
    predictions (by the rest of their inputs). ``step`` starts a fresh one. A shallow copy (the
    expert's probe in ``crossing_acceleration``) shares the position array and so may share the
    memo; predictions are keyed by speed, which the probe changes.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        self._memo: dict[Any, Any] = {}
        super().__init__(*args, **kwargs)

    # --- memoised geometry --------------------------------------------------------------------

    def lane_coordinates(self, lane: AbstractLane) -> tuple[float, float]:
        """``lane.local_coordinates(self.position)``: a pure function of the lane and a position
        that only ``step`` changes, so computed once per lane and step."""
        memo = self._memo
        value = memo.get(lane)
        if value is None:
            value = memo[lane] = lane.local_coordinates(self.position)
        return value

    def step(self, dt: float) -> None:
        self._memo = {}
        road = self.road
        if isinstance(road, FastRoad):
            road.moved()
        super().step(dt)

    def on_state_update(self) -> None:
        """``Vehicle.on_state_update`` with ``RoadNetwork.get_closest_lane_index`` inlined: the
        same distances (``AbstractLane.distance_with_heading``, heading weight 1) in the same
        order and the same ``np.argmin``; the coordinates it computes on every lane go to the
        memo, where the lane search of the next decisions finds them."""
        road = self.road
        if not road:
            return
        memo, position, heading = self._memo, self.position, self.heading
        indexes, distances = [], []
        for _from, to_dict in road.network.graph.items():
            for _to, lanes in to_dict.items():
                for _id, lane in enumerate(lanes):
                    if type(lane).distance_with_heading is not AbstractLane.distance_with_heading:
                        distances.append(lane.distance_with_heading(position, heading))
                    else:
                        s, r = memo[lane] = lane.local_coordinates(position)
                        angle = np.abs(lane.local_angle(heading, s))
                        distances.append(abs(r) + max(s - lane.length, 0) + max(0 - s, 0)
                                         + 1.0 * angle)
                    indexes.append((_from, _to, _id))
        self.lane_index = indexes[int(np.argmin(distances))]
        self.lane = road.network.get_lane(self.lane_index)
        if road.record_history:
            self.history.appendleft(self.create_from(self))

    def lane_distance_to(self, other: Any, lane: Any = None) -> float:
        """``RoadUser.lane_distance_to`` (then ``RoadObject.lane_distance_to``) on memoised
        coordinates: the same subtractions of the same numbers."""
        if not other:
            return np.nan
        mine, theirs = self.lane_index, getattr(other, "lane_index", None)
        if lane is None and theirs is not None and theirs[:2] != mine[:2]:
            s_self = self.lane_coordinates(self.lane)[0]
            s_other = _coordinates(other, other.lane)[0]
            if theirs[0] == mine[1]:
                return float(self.lane.length - s_self + s_other)
            if theirs[1] == mine[0]:
                return float(-(s_self + other.lane.length - s_other))
        if not lane:
            lane = self.lane
        return _coordinates(other, lane)[0] - self.lane_coordinates(lane)[0]

    def predict_trajectory_constant_speed(self, times: np.ndarray):
        """``ControlledVehicle.predict_trajectory_constant_speed``, memoised."""
        positions, headings, _ = self.prediction(times)
        return positions, headings

    def prediction(self, times: np.ndarray) -> tuple[tuple, tuple, np.ndarray]:
        """Predicted positions and headings (``ControlledVehicle``'s, computed once per state),
        plus the positions stacked into one array for vectorised pre-checks. Keyed on everything
        the prediction reads besides the position (lane, route, speed, times); signed zeros are
        told apart. ``RegulatedRoad`` asks for it once per pair of vehicles."""
        speed = self.speed
        key = ("prediction", times.tobytes(), self.lane_index,
               tuple(self.route) if self.route else None, speed, math.copysign(1.0, speed))
        value = self._memo.get(key)
        if value is None:
            positions, headings = super().predict_trajectory_constant_speed(times)
            value = self._memo[key] = (positions, headings, np.array(positions, dtype=float))
        return value

    # --- the decisions, with np.clip on one number replaced by _clip --------------------------

    def follow_road(self) -> None:
        """``ControlledVehicle.follow_road``; ``AbstractLane.after_end`` on memoised coordinates."""
        network = self.road.network
        lane = network.get_lane(self.target_lane_index)
        if self.lane_coordinates(lane)[0] > lane.length - lane.VEHICLE_LENGTH / 2:
            self.target_lane_index = network.next_lane(
                self.target_lane_index, route=self.route, position=self.position,
                np_random=self.road.np_random)

    def steering_control(self, target_lane_index: Any) -> float:
        """``ControlledVehicle.steering_control`` line by line, on memoised coordinates."""
        target_lane = self.road.network.get_lane(target_lane_index)
        lane_coords = self.lane_coordinates(target_lane)
        lane_next_coords = lane_coords[0] + self.speed * self.TAU_PURSUIT
        lane_future_heading = target_lane.heading_at(lane_next_coords)
        lateral_speed_command = -self.KP_LATERAL * lane_coords[1]
        heading_command = np.arcsin(_clip(lateral_speed_command / utils.not_zero(self.speed),
                                          -1, 1))
        heading_ref = lane_future_heading + _clip(heading_command, -np.pi / 4, np.pi / 4)
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = np.arcsin(_clip(
            self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1))
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        steering_angle = _clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        return float(steering_angle)

    def acceleration(self, ego_vehicle: Any, front_vehicle: Any = None,
                     rear_vehicle: Any = None) -> float:
        """``IDMVehicle.acceleration`` line by line."""
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            ego_target_speed = _clip(ego_target_speed, 0, ego_vehicle.lane.speed_limit)
        acceleration = self.COMFORT_ACC_MAX * (1 - np.power(
            max(ego_vehicle.speed, 0) / abs(utils.not_zero(ego_target_speed)), self.DELTA))
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * np.power(
                self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d), 2)
        return acceleration


class FastBackgroundVehicle(FastVehicle, BackgroundVehicle):
    """``BackgroundVehicle`` on the fast engine."""

    def act(self, action: Any = None) -> None:
        """``IDMVehicle.act`` line by line, with ``_clip``."""
        if self.crashed:
            return
        action = {}
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = self.steering_control(self.target_lane_index)
        action["steering"] = _clip(action["steering"], -self.MAX_STEERING_ANGLE,
                                   self.MAX_STEERING_ANGLE)
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        action["acceleration"] = self.acceleration(ego_vehicle=self, front_vehicle=front_vehicle,
                                                   rear_vehicle=rear_vehicle)
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self,
                                                                       self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle)
            action["acceleration"] = min(action["acceleration"], target_idm_acceleration)
        action["acceleration"] = _clip(action["acceleration"], -self.ACC_MAX, self.ACC_MAX)
        Vehicle.act(self, action)


class FastCommandVehicle(FastVehicle, CommandVehicle):
    """``CommandVehicle`` on the fast engine."""

    def act(self, action: Any = None) -> None:
        """``CommandVehicle.act`` line by line, with ``_clip``."""
        if self.crashed:
            return
        accel, lateral = self.command
        if self.mode == "accel_steer":
            if self.lane_index[:2] == self.target_lane_index[:2]:
                self.target_lane_index = self.lane_index
            self.follow_road()
            steering = -float(lateral)
        else:
            self.follow_road()
            steering = self.steering_control(self.target_lane_index)
        steering = float(_clip(steering, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))
        accel = max(float(accel), -self.speed / self.sim_step)
        Vehicle.act(self, {"steering": steering, "acceleration": accel})


class _Vehicles(list):
    """``road.vehicles`` that counts its changes, so that the road knows when its neighbour
    buckets are out of date."""

    version = 0

    def _changed(self) -> None:
        self.version += 1


def _counting(name: str):
    method = getattr(list, name)

    def mutate(self, *args):
        self._changed()
        return method(self, *args)

    mutate.__name__ = name
    return mutate


for _name in ("append", "extend", "insert", "remove", "pop", "clear", "sort", "reverse",
              "__setitem__", "__delitem__", "__iadd__", "__imul__"):
    setattr(_Vehicles, _name, _counting(_name))


class FastRoad(JoinedLanesRoad):
    """``JoinedLanesRoad`` with bucketed neighbour search and a collision broad phase."""

    def __init__(self, *args: Any, **kwargs: Any):
        self._epoch = 0  # bumped whenever a vehicle moves
        self._buckets: dict[AbstractLane, list] = {}
        self._buckets_key: tuple = ()
        super().__init__(*args, **kwargs)

    @property
    def vehicles(self) -> list:
        return self._vehicles

    @vehicles.setter
    def vehicles(self, value: list) -> None:
        self._vehicles = _Vehicles(value)
        self.moved()

    def moved(self) -> None:
        self._epoch += 1

    # --- neighbour search ---------------------------------------------------------------------

    def _bucket(self, lane: AbstractLane) -> list[tuple[int, Any, float]]:
        """(index in ``vehicles + objects``, object, longitudinal) of every object on ``lane``
        (``on_lane`` with margin 1, as ``neighbour_vehicles`` tests), in list order; built once
        per move of the traffic and change of the vehicle list."""
        key = (self._epoch, self._vehicles.version, id(self.objects), len(self.objects))
        if key != self._buckets_key:
            self._buckets, self._buckets_key = {}, key
        bucket = self._buckets.get(lane)
        if bucket is None:
            bucket = self._buckets[lane] = []
            for i, v in enumerate(self._vehicles + self.objects):
                if isinstance(v, Landmark):
                    continue
                s_v, lat_v = _coordinates(v, lane)
                if lane.on_lane(v.position, s_v, lat_v, margin=1):
                    bucket.append((i, v, s_v))
        return bucket

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """``JoinedLanesRoad.neighbour_vehicles`` from the buckets of the joined lanes.

        The stock search visits every object in list order, places it on the first joined lane
        it is on and keeps the nearest ahead (the last of equals) and behind (the first of
        equals). Here each object also goes to the first bucket, in link order, that holds it,
        and the candidates are visited in list order, so the same comparisons pick the same
        vehicles; objects on none of the lanes could not have been picked."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        links = self._links(lane_index)
        s = _coordinates(vehicle, links[0][0])[0]
        if len(links) == 1:
            candidates = [(v, s_v + links[0][1]) for _, v, s_v in self._bucket(links[0][0])]
        else:
            placed: dict[int, tuple[Any, float]] = {}
            for lane, offset in links:
                for i, v, s_v in self._bucket(lane):
                    if i not in placed:
                        placed[i] = (v, s_v + offset)
            candidates = [placed[i] for i in sorted(placed)]
        s_front = s_rear = None
        v_front = v_rear = None
        for v, s_v in candidates:
            if v is vehicle:
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front, v_front = s_v, v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear, v_rear = s_v, v
        return v_front, v_rear

    # --- dynamics -----------------------------------------------------------------------------

    def step(self, dt: float) -> None:
        """``Road.step``: every vehicle steps, then ``handle_collisions`` for each pair in the same
        order, skipping the pairs that ``RoadObject._is_colliding``'s own pre-check would reject
        (farther apart than half their diagonals plus ``speed * dt`` of the first), which leave
        every vehicle unchanged. The filter's distances are vectorised; ``MARGIN`` covers their
        rounding, so every pair the pre-check could accept reaches the exact test."""
        self.moved()
        vehicles, objects = self._vehicles, self.objects
        for vehicle in vehicles:
            vehicle.step(dt)
        self.moved()
        n = len(vehicles)
        everything = list(vehicles) + list(objects)
        if n == 0:
            return
        xy = np.array([o.position for o in everything], dtype=float)
        half = np.array([o.diagonal for o in everything], dtype=float) / 2
        reach = np.array([v.speed for v in vehicles], dtype=float) * dt
        dist = np.sqrt(((xy[:n, None, :] - xy[None, :, :]) ** 2).sum(axis=2))
        # np.nonzero walks row by row, columns in order: vehicle i against vehicles j > i, then
        # the objects, as Road.step does.
        close = ~(dist > half[:n, None] + half[None, :] + reach[:, None] + MARGIN)  # NaN: test
        for i, j in zip(*np.nonzero(np.triu(close, k=1))):
            vehicles[i].handle_collisions(everything[j], dt)


class FastPriorityRoad(FastRoad, PriorityRoad):
    """``PriorityRoad`` on the fast engine: regulation as ``RegulatedRoad.step`` does it, with
    memoised predictions and a vectorised pre-check in the conflict test."""

    def step(self, dt: float) -> None:
        """``RegulatedRoad.step``'s regulation, then ``FastRoad.step`` (``Road.step``)."""
        self.steps += 1
        if self.steps % int(1 / dt / self.REGULATION_FREQUENCY) == 0:
            self.enforce_road_rules()
        FastRoad.step(self, dt)

    @staticmethod
    def is_conflict_possible(v1: Any, v2: Any, horizon: float = PriorityRoad.CONFLICT_HORIZON,
                             step: float = 0.25) -> bool | None:
        """``RegulatedRoad.is_conflict_possible``: the same predictions (memoised) and, at each
        time in order, the same distance pre-check and rectangle test; times where the vectorised
        distance exceeds ``LENGTH + MARGIN`` are skipped, as the exact pre-check would skip them."""
        if not (isinstance(v1, FastVehicle) and isinstance(v2, FastVehicle)):
            return PriorityRoad.is_conflict_possible(v1, v2, horizon, step)
        times = np.arange(step, horizon, step)
        positions_1, headings_1, xy1 = v1.prediction(times)
        positions_2, headings_2, xy2 = v2.prediction(times)
        k = min(len(xy1), len(xy2))  # zip(strict=False)
        near = ~(np.sqrt(((xy2[:k] - xy1[:k]) ** 2).sum(axis=1)) > v1.LENGTH + MARGIN)
        for t in np.flatnonzero(near):
            position_1, position_2 = positions_1[t], positions_2[t]
            if np.linalg.norm(position_2 - position_1) > v1.LENGTH:
                continue
            if utils.rotated_rectangles_intersect(
                    (position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, headings_1[t]),
                    (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, headings_2[t])):
                return True
        return None


FAST_ROADS: dict[type[Road], type[Road]] = {JoinedLanesRoad: FastRoad,
                                            PriorityRoad: FastPriorityRoad}


class FastHighwayBackend(HighwayBackend):
    """``HighwayBackend`` with the fast vehicles and the fast version of the scene's road."""

    agent_class = FastCommandVehicle
    background_class: type[IDMVehicle] = FastBackgroundVehicle

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.road_class = FAST_ROADS[self.road_class or self.scene.road_class]
