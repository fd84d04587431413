"""The fast engine's vehicles (``envs.highway.fast``): our background and agent vehicles with
their lane coordinates, direction, velocity and constant-speed predictions memoised per state,
answered from the road's arrays where those are fresh (``traffic.Traffic``), and highway-env's
decisions copied line by line with ``_clip`` for ``np.clip`` of one number.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.kinematics import Vehicle

from roadmimic.envs.highway import kernels as K
from roadmimic.envs.highway.vehicles import BackgroundVehicle, CommandVehicle


class FastRoadBase:
    """What a fast vehicle asks of its road where the road is a fast one (``fast.FastRoad``):
    ``fresh_traffic()`` (the arrays, if they are the state now), ``moved()`` (a vehicle moved),
    ``locating`` (the vehicles whose lane search waits for the others) and
    ``predicted(vehicle, times)`` (the kernels' predictions)."""

    locating: list | None = None


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of one number (``lo <= hi``): comparisons only, so the same value, NaN too."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


def coordinates_on(obj: Any, lane: AbstractLane) -> tuple[float, float]:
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

    @classmethod
    def create_random(cls, road: Any, speed: float | None = None, lane_from: str | None = None,
                      lane_to: str | None = None, lane_id: int | None = None,
                      spacing: float = 1) -> FastVehicle:
        """``Vehicle.create_random`` line by line, the longitudinal positions of the vehicles
        already on the road memoised (``coordinates_on``): a reset places each vehicle behind all
        the others, which asks every vehicle's position on the lane once per new vehicle."""
        _from = lane_from or road.np_random.choice(list(road.network.graph.keys()))
        _to = lane_to or road.np_random.choice(list(road.network.graph[_from].keys()))
        _id = (lane_id if lane_id is not None
               else road.np_random.choice(len(road.network.graph[_from][_to])))
        lane = road.network.get_lane((_from, _to, _id))
        if speed is None:
            if lane.speed_limit is not None:
                speed = road.np_random.uniform(0.7 * lane.speed_limit, 0.8 * lane.speed_limit)
            else:
                speed = road.np_random.uniform(Vehicle.DEFAULT_INITIAL_SPEEDS[0],
                                               Vehicle.DEFAULT_INITIAL_SPEEDS[1])
        default_spacing = 12 + 1.0 * speed
        offset = spacing * default_spacing * np.exp(-5 / 40 * len(road.network.graph[_from][_to]))
        x0 = (np.max([coordinates_on(v, lane)[0] for v in road.vehicles]) if len(road.vehicles)
              else 3 * offset)
        x0 += offset * road.np_random.uniform(0.9, 1.1)
        return cls(road, lane.position(x0, 0), lane.heading_at(x0), speed)

    # --- memoised geometry --------------------------------------------------------------------

    def lane_coordinates(self, lane: AbstractLane) -> tuple[float, float]:
        """``lane.local_coordinates(self.position)``: a pure function of the lane and a position
        that only ``step`` changes, so computed once per lane and step, or read from the road's
        fresh arrays (``Traffic.coordinates``)."""
        memo = self._memo
        value = memo.get(lane)
        if value is None:
            road = self.road
            traffic = road.fresh_traffic() if isinstance(road, FastRoadBase) else None
            if traffic is not None:
                value = traffic.coordinates(self, lane)
            if value is None:
                value = lane.local_coordinates(self.position)
            memo[lane] = value
        return value

    def step(self, dt: float) -> None:
        self._memo = {}
        road = self.road
        if isinstance(road, FastRoadBase):
            road.moved()
        super().step(dt)

    def on_state_update(self) -> None:
        """``Vehicle.on_state_update``; inside ``FastRoad.step`` the closest-lane search is done
        for all vehicles together once they have all moved (``FastRoad.locate``): it reads only
        the vehicle's own position and heading, which no other vehicle's step changes."""
        road = self.road
        if isinstance(road, FastRoadBase) and road.locating is not None:
            road.locating.append(self)
            return
        super().on_state_update()

    def locate(self, table: list, bounds: list[float]) -> None:
        """The rest of ``Vehicle.on_state_update``, with ``get_closest_lane_index`` computed in
        fewer lanes: exact distances (``AbstractLane.distance_with_heading``'s operations, the
        coordinates kept in the memo) in the order of their lower bounds (``LaneBounds``) until
        the next bound exceeds the best distance. A lane not evaluated is farther than the best,
        so it is neither the minimum nor equal to it, and the first of equal minima is the stock
        index."""
        memo, position, heading = self._memo, self.position, self.heading
        n = len(table)
        order = list(range(n))
        if not any(b != b for b in bounds):  # NaN: evaluate every lane
            order.sort(key=bounds.__getitem__)
        distances = [math.inf] * n
        best = math.inf
        for k in order:
            if bounds[k] > best:
                break
            lane = table[k][1]
            if type(lane).distance_with_heading is not AbstractLane.distance_with_heading:
                d = lane.distance_with_heading(position, heading)
            else:
                s, r = memo[lane] = lane.local_coordinates(position)
                angle = np.abs(lane.local_angle(heading, s))
                d = abs(r) + max(s - lane.length, 0) + max(0 - s, 0) + 1.0 * angle
            distances[k] = d
            best = min(best, d)
        if any(d != d for d in distances):
            k = int(np.argmin(distances))
        else:  # the first minimum, as np.argmin
            k = min(range(n), key=distances.__getitem__)
        self.lane_index = table[k][0]
        self.lane = self.road.network.get_lane(self.lane_index)
        if self.road.record_history:
            self.history.appendleft(self.create_from(self))

    @property
    def direction(self) -> np.ndarray:
        """``RoadObject.direction``, once per heading (read-only: it is shared)."""
        value = self._memo.get("direction")
        if value is None:
            value = self._memo["direction"] = np.array([np.cos(self.heading),
                                                        np.sin(self.heading)])
            value.flags.writeable = False
        return value

    @property
    def velocity(self) -> np.ndarray:
        """``Vehicle.velocity`` (``speed * direction``), once per heading and speed."""
        speed = self.speed
        key = ("velocity", speed, math.copysign(1.0, speed))
        value = self._memo.get(key)
        if value is None:
            value = self._memo[key] = speed * self.direction
            value.flags.writeable = False
        return value

    def _rows(self, *others: Any) -> tuple | None:
        """(fresh arrays, this vehicle's row, the rows of ``others``; -1 for ``None``), or
        ``None`` where the arrays cannot answer: the expert's questions on the kernels."""
        road = self.road
        traffic = road.fresh_traffic() if isinstance(road, FastRoadBase) else None
        if traffic is None:
            return None
        rows = traffic.rows
        found = [rows.get(id(self))] + [-1 if o is None else rows.get(id(o)) for o in others]
        return None if None in found else (traffic, *found)

    def lane_distance_to(self, other: Any, lane: Any = None) -> float:
        """``RoadUser.lane_distance_to`` (then ``RoadObject.lane_distance_to``):
        ``kernels.lane_distance`` on fresh arrays, else on memoised coordinates, the same
        subtractions of the same numbers."""
        if not other:
            return np.nan
        found = self._rows(other) if lane is None else None
        if found is not None:
            traffic, i, j = found
            return float(K.lane_distance(traffic.lanes, traffic.cars, traffic.cs, i, j))
        mine, theirs = self.lane_index, getattr(other, "lane_index", None)
        if lane is None and theirs is not None and theirs[:2] != mine[:2]:
            s_self = self.lane_coordinates(self.lane)[0]
            s_other = coordinates_on(other, other.lane)[0]
            if theirs[0] == mine[1]:
                return float(self.lane.length - s_self + s_other)
            if theirs[1] == mine[0]:
                return float(-(s_self + other.lane.length - s_other))
        if not lane:
            lane = self.lane
        return coordinates_on(other, lane)[0] - self.lane_coordinates(lane)[0]

    def predict_trajectory_constant_speed(self, times: np.ndarray):
        """``ControlledVehicle.predict_trajectory_constant_speed``, memoised."""
        x, y, h = self.prediction(times)
        return (tuple(np.array(xy) for xy in zip(x.tolist(), y.tolist())), tuple(h.tolist()))

    def prediction(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``ControlledVehicle``'s predicted positions (x, y) and headings as arrays, computed
        once per state. Keyed on everything the prediction reads besides the position (lane,
        route, speed, times); signed zeros are told apart. ``RegulatedRoad`` asks for it once
        per pair of vehicles."""
        speed = self.speed
        key = ("prediction", times.tobytes(), self.lane_index,
               tuple(self.route) if self.route else None, speed, math.copysign(1.0, speed))
        value = self._memo.get(key)
        if value is None:
            road = self.road
            value = road.predicted(self, times) if isinstance(road, FastRoadBase) else None
            if value is None:
                positions, headings = super().predict_trajectory_constant_speed(times)
                xy = np.array(positions, dtype=float).reshape(-1, 2)
                value = (np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]),
                         np.array(headings, dtype=float))
            self._memo[key] = value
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
        """``IDMVehicle.acceleration``: ``kernels.acceleration`` on fresh arrays, else line by
        line."""
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        found = self._rows(ego_vehicle, front_vehicle)
        if found is not None:
            traffic, i, e, f = found
            return K.acceleration(traffic.lanes, traffic.cars, traffic.cs,
                                  traffic.expert_powers(), i, e, f)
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


    def desired_gap(self, ego_vehicle: Any, front_vehicle: Any = None,
                    projected: bool = True) -> float:
        """``IDMVehicle.desired_gap``: ``kernels.desired_gap`` on fresh arrays."""
        found = self._rows(ego_vehicle, front_vehicle) if projected and front_vehicle else None
        if found is not None:
            traffic, i, e, f = found
            return K.desired_gap(traffic.cars, i, e, f)
        return super().desired_gap(ego_vehicle, front_vehicle, projected)

    def mobil(self, lane_index: Any) -> bool:
        """``IDMVehicle.mobil``: ``kernels.mobil`` on fresh arrays (which hold this vehicle's
        target lane), else highway-env's."""
        found = self._rows()
        if found is not None:
            traffic, i = found
            k = traffic.row.get(lane_index)
            if k is not None and traffic.cars[i]["target"] == traffic.row[self.target_lane_index]:
                return bool(K.mobil(traffic.lanes, traffic.cars, traffic.cs, traffic.cl,
                                    traffic.links, traffic.expert_powers(), i, k))
        return super().mobil(lane_index)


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
    """``CommandVehicle`` on the fast engine: its ``act`` with ``_clip`` for ``np.clip``."""

    clip = staticmethod(_clip)
