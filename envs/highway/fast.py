"""The fast highway-env engine: the stock backend's roads and vehicles, computing the same numbers
with less work. Selected by the scenario field ``engine: fast`` (the default; ``stock`` is
``HighwayBackend`` as it is).

The frames run on compiled kernels: ``FastRoad.simulate`` steps the road's vehicles as arrays
(``envs.highway.traffic``, ``envs.highway.kernels``), highway-env's arithmetic line by line with
numpy's own transcendental functions called once per frame for all vehicles. Between frames the
vehicle objects are the state again, and while nothing has moved them the arrays answer the
expert's and the snapshot's questions too (neighbours, lane coordinates, IDM, MOBIL). Where the
kernels do not model a road (another lane or vehicle class, or a machine whose numpy they do not
reproduce: ``traffic.calibrated``), the road steps in Python with the levers below, which serve the
expert and ``road.act()``/``road.step()`` callers as well.

Every lever keeps trajectories bit-identical to the stock engine: it either *memoises* a pure
function of state that does not change between two moves (calling highway-env's own function once
instead of many times), *skips* work whose outcome is known without changing any value (a
conservative filter before the exact test, with a margin far above rounding error), or replaces a
numpy call on one number by comparisons that give the same value (``_clip``). Floating-point
arithmetic that results depend on is highway-env's own, on the same inputs in the same order. The
levers, each documented where defined:

- lane coordinates, direction and velocity memoised per vehicle until it moves
  (``FastVehicle.lane_coordinates``), the coordinates filled by the closest-lane search of the move
  itself, which evaluates only the lanes that cheap bounds cannot rule out (``FastVehicle.locate``,
  ``LaneBounds``);
- neighbour search over per-lane buckets built once per move of the traffic
  (``FastRoad.neighbour_vehicles``) instead of every vehicle scanning every vehicle, and the
  observation's ``lane_neighbours`` block from the kernels (``FastRoad.lane_neighbours``);
- a broad phase before highway-env's collision test (``FastRoad.step``);
- constant-speed predictions memoised per vehicle state, taken from the kernels' prediction of
  every vehicle at once between frames, the expert's probe too (``FastRoad.predicted``), and the
  kernels' conservative filter before the exact conflict test of ``RegulatedRoad``, which runs
  only where the filter cannot decide (``FastPriorityRoad.is_conflict_possible``,
  ``kernels.pair_candidates``);
- ``np.clip`` of one number as two comparisons (``_clip``) in the decisions, copied line by line;
- resets: ``create_random`` on memoised coordinates, the closest lane of new vehicles on the kernels
  (``FastRouteNetwork``).

Nothing in highway-env is patched: the fast classes subclass ours and are injected through
``HighwayBackend``'s ``agent_class``, ``background_class`` and ``road_class``. The memos and arrays
assume what highway-env's simulation loop guarantees: a vehicle's position, heading and lane change
only in its ``step`` (``road.step``), vehicles join or leave only through ``road.vehicles``, and
between two frames only the agents' commands change (``CommandVehicle.set_command``); whoever
changes more calls ``road.moved()``. The design: docs/architecture.md#the-fast-highway-env-engine.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from roadmimic.envs.highway import kernels as K
from roadmimic.envs.highway.backend import HighwayBackend
from roadmimic.envs.highway.scenes import JoinedLanesRoad, PriorityRoad, RouteNetwork
from roadmimic.envs.highway.traffic import Conflicts, Lanes, Traffic
from roadmimic.envs.highway.vehicles import BackgroundVehicle, CommandVehicle

# What every filter gives away: work is skipped only when a bound computed in another order misses
# the exact test by more than this. Rounding at the 20 km a road may span is ~1e-11 m.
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


class LaneBounds:
    """Cheap bounds on the lane coordinates of many positions on every lane at once.

    From plain elementwise arithmetic on each lane's own parameters (straight and sine lanes:
    start, direction, amplitude; circular lanes: centre, radius; other lanes give no bounds): a
    lower bound on ``|lateral|`` and an interval holding the longitudinal coordinate. They differ
    from ``local_coordinates``'s values by rounding only (~1e-11 m on roads of up to 20 km), and
    ``MARGIN`` is given away, so a lane is ruled out only when the exact test could not pass.
    """

    def __init__(self, lanes: list[AbstractLane]):
        def column(f, default=0.0):
            return np.array([f(lane) if type(lane) in self.KINDS else default for lane in lanes],
                            dtype=float)

        kinds = [type(lane) for lane in lanes]
        self.straight = np.array([k in (StraightLane, SineLane) for k in kinds])
        self.circular = np.array([k is CircularLane for k in kinds])
        self.x0 = column(lambda ln: (ln.center if type(ln) is CircularLane else ln.start)[0])
        self.y0 = column(lambda ln: (ln.center if type(ln) is CircularLane else ln.start)[1])
        straight = (StraightLane, SineLane)
        self.ux = column(lambda ln: ln.direction[0] if type(ln) in straight else 0.0)
        self.uy = column(lambda ln: ln.direction[1] if type(ln) in straight else 0.0)
        self.nx = column(lambda ln: ln.direction_lateral[0] if type(ln) in straight else 0.0)
        self.ny = column(lambda ln: ln.direction_lateral[1] if type(ln) in straight else 0.0)
        self.slack = column(lambda ln: abs(ln.amplitude) if type(ln) is SineLane else 0.0)
        self.radius = column(lambda ln: ln.radius if type(ln) is CircularLane else 0.0)
        self.length = np.array([float(lane.length) for lane in lanes])
        self.vehicle_length = np.array([float(lane.VEHICLE_LENGTH) for lane in lanes])
        # on_lane (margin 1): |lateral| <= width / 2 + 1 for lanes whose width_at is constant
        self.half_width = column(lambda ln: ln.width / 2 + 1, default=math.inf)

    KINDS = (StraightLane, SineLane, CircularLane)

    def of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lower bound on |lateral|, lower and upper bound on longitudinal), each (len(xy), L)."""
        ex = xy[:, :1] - self.x0
        ey = xy[:, 1:] - self.y0
        s = ex * self.ux + ey * self.uy
        lateral = np.where(self.straight, np.abs(ex * self.nx + ey * self.ny) - self.slack,
                           np.where(self.circular, np.abs(self.radius - np.hypot(ex, ey)),
                                    -np.inf)) - MARGIN
        s_lo = np.where(self.straight, s - MARGIN, -np.inf)
        s_hi = np.where(self.straight, s + MARGIN, np.inf)
        return lateral, s_lo, s_hi

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Lower bounds on ``distance_with_heading`` (whose heading term is >= 0)."""
        lateral, s_lo, s_hi = self.of(xy)
        return (np.maximum(lateral, 0.0) + np.maximum(s_lo - self.length, 0.0)
                + np.maximum(-s_hi, 0.0) - 2 * MARGIN)

    def may_hold(self, xy: np.ndarray) -> np.ndarray:
        """Where ``on_lane(position, margin=1)`` may be true (``|lateral| <= width / 2 + 1`` and
        ``-VEHICLE_LENGTH <= s < length + VEHICLE_LENGTH``); with NaN, it may."""
        lateral, s_lo, s_hi = self.of(xy)
        return ~((lateral > self.half_width) | (s_hi < -self.vehicle_length)
                 | (s_lo >= self.length + self.vehicle_length))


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
        already on the road memoised (``_coordinates``): a reset places each vehicle behind all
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
        x0 = (np.max([_coordinates(v, lane)[0] for v in road.vehicles]) if len(road.vehicles)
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
            traffic = road.fresh_traffic() if isinstance(road, FastRoad) else None
            if traffic is not None:
                value = traffic.coordinates(self, lane)
            if value is None:
                value = lane.local_coordinates(self.position)
            memo[lane] = value
        return value

    def step(self, dt: float) -> None:
        self._memo = {}
        road = self.road
        if isinstance(road, FastRoad):
            road.moved()
        super().step(dt)

    def on_state_update(self) -> None:
        """``Vehicle.on_state_update``; inside ``FastRoad.step`` the closest-lane search is done
        for all vehicles together once they have all moved (``FastRoad.locate``): it reads only
        the vehicle's own position and heading, which no other vehicle's step changes."""
        road = self.road
        if isinstance(road, FastRoad) and road.locating is not None:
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
        traffic = road.fresh_traffic() if isinstance(road, FastRoad) else None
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
            value = road.predicted(self, times) if isinstance(road, FastRoad) else None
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


class FastRouteNetwork(RouteNetwork):
    """``RouteNetwork`` whose closest-lane search with a heading runs on the kernels
    (``Lanes.closest``), for the vehicles a reset creates."""

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None):
        if heading is not None:
            graph = self.graph
            key = (graph, sum(len(lanes) for tos in graph.values() for lanes in tos.values()))
            cached = self.__dict__.get("_lanes_of")
            if cached is None or cached[0] is not key[0] or cached[1] != key[1]:
                cached = self._lanes_of = (*key, Lanes.of(self))
            if cached[2] is not None:
                return cached[2].closest(position, heading)
        return super().get_closest_lane_index(position, heading)


class FastRoad(JoinedLanesRoad):
    """``JoinedLanesRoad`` with bucketed neighbour search and a collision broad phase."""

    network_class = FastRouteNetwork

    def __init__(self, *args: Any, **kwargs: Any):
        self._epoch = 0  # bumped whenever a vehicle moves
        self._state_key: tuple = ()
        self._buckets: dict[AbstractLane, list] = {}
        self.locating: list | None = None  # vehicles whose lane search waits for the others
        super().__init__(*args, **kwargs)

    @property
    def vehicles(self) -> list:
        return self._vehicles

    @vehicles.setter
    def vehicles(self, value: list) -> None:
        traffic = self.fresh_traffic()
        self._vehicles = _Vehicles(value)
        self.moved()
        if traffic is not None:  # vehicles removed: the arrays stay the state
            traffic.keep(self._vehicles)

    def moved(self) -> None:
        self._epoch += 1

    def simulate(self, frames: int, dt: float) -> None:
        """``JoinedLanesRoad.simulate`` on the compiled kernels (``envs.highway.traffic``), or
        frame by frame in Python where they do not model the road."""
        traffic = self._traffic()
        if traffic is None:
            super().simulate(frames, dt)
            return
        traffic.gather()
        regulate = self._regulation(traffic, dt)
        try:
            for _ in range(frames):
                traffic.frame(dt, regulate)
        finally:
            traffic.scatter()

    def fresh_traffic(self) -> Traffic | None:
        """The arrays, if they are the vehicles' state now (``Traffic.fresh``)."""
        cached = self.__dict__.get("_traffic_of")
        if cached is None or cached[1] is None or not cached[1].fresh():
            return None
        return cached[1]

    def predicted(self, vehicle: Any, times: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """``vehicle.predict_trajectory_constant_speed(times)`` as ``FastVehicle.prediction``'s
        arrays, from the kernels, which predict every vehicle at once (``Traffic.predict``, once
        per state of the traffic: the junction rules and the observation's ``junction`` block ask
        for most vehicles' predictions every step). A copy of a vehicle that holds its position
        array, lane and route (the expert's probe, at another speed) is predicted as that vehicle
        at its own speed: the prediction reads nothing else. ``None`` where the arrays are not
        the state now or hold no such vehicle."""
        traffic = self.fresh_traffic()
        if traffic is None:
            return None
        state = (self._epoch, id(self._vehicles), self._vehicles.version, times.tobytes())
        cached = self.__dict__.get("_predicted")
        if cached is None or cached[0] != state:
            rows = {id(v): i for i, v in enumerate(traffic.vehicles)}
            at = {id(v.position): i for i, v in enumerate(traffic.vehicles)}
            cached = self._predicted = (state, rows, at, *traffic.predict(times))
        _, rows, at, px, py, ph = cached
        i = rows.get(id(vehicle))
        if i is None:
            i = at.get(id(vehicle.position))
            row = traffic.vehicles[i] if i is not None else None
            if (row is None or vehicle.position is not row.position
                    or vehicle.lane_index != row.lane_index or vehicle.route != row.route):
                return None
            px, py, ph = traffic.predict(times, [i], [vehicle.speed])
            i = 0
        return px[i], py[i], ph[i]

    def lane_neighbours(self, vehicle: Any) -> tuple[float, ...] | None:
        """The observation block ``features.lane_neighbours`` from the kernels on fresh arrays
        (``Traffic.lane_neighbours``); ``None``: compute it in Python."""
        traffic = self.fresh_traffic()
        return None if traffic is None else traffic.lane_neighbours(vehicle)

    def adopt(self) -> None:
        """Read the vehicles into the arrays now (constants included), so that the questions
        asked before the first ``simulate`` are answered by the kernels too."""
        self.moved()
        traffic = self._traffic()
        if traffic is not None:
            traffic.gather()
            traffic.mark_fresh()

    def _traffic(self) -> Traffic | None:
        """This road as arrays (built once per network), bound to its vehicles and objects."""
        graph = self.network.graph
        cached = self.__dict__.get("_traffic_of")
        if cached is None or cached[0] is not graph:
            cached = self._traffic_of = (graph, Traffic.build(self, FastBackgroundVehicle,
                                                              FastCommandVehicle))
        traffic = cached[1]
        if traffic is None or self.record_history:  # the kernels keep no history
            return None
        return traffic if traffic.bind(self._vehicles, self.objects) else None

    def _regulation(self, traffic: Traffic, dt: float) -> Any:
        """What ``step`` does before the vehicles move; a plain road, nothing."""
        return None

    def lane_table(self) -> list[tuple[tuple, AbstractLane]]:
        """Every lane with its index, in ``get_closest_lane_index``'s order (and its bounds)."""
        if self.__dict__.get("_lane_graph") is not self.network.graph:
            self._lane_table = [((_from, _to, _id), lane)
                                for _from, to_dict in self.network.graph.items()
                                for _to, lanes in to_dict.items()
                                for _id, lane in enumerate(lanes)]
            self._lane_column = {lane: k for k, (_, lane) in enumerate(self._lane_table)}
            self._lane_bounds = LaneBounds([lane for _, lane in self._lane_table])
            self._lane_graph = self.network.graph
        return self._lane_table

    def _state(self) -> tuple[list, np.ndarray]:
        """``vehicles + objects`` and where each may be on each lane (``LaneBounds.may_hold``),
        once per move of the traffic and change of the vehicle list."""
        key = (self._epoch, self._vehicles.version, id(self.objects), len(self.objects))
        if key != self._state_key:
            everything = self._vehicles + self.objects
            self.lane_table()
            xy = np.array([o.position for o in everything], dtype=float).reshape(-1, 2)
            self._everything, self._may_hold = everything, self._lane_bounds.may_hold(xy)
            self._buckets, self._state_key = {}, key
        return self._everything, self._may_hold

    def _bucket(self, lane: AbstractLane) -> list[tuple[int, Any, float]]:
        """(index in ``vehicles + objects``, object, longitudinal) of every object on ``lane``
        (``on_lane`` with margin 1, as ``neighbour_vehicles`` tests), in list order. Objects that
        ``LaneBounds`` rules out are not tested."""
        everything, may_hold = self._state()
        bucket = self._buckets.get(lane)
        if bucket is None:
            bucket = self._buckets[lane] = []
            for i in np.flatnonzero(may_hold[:, self._lane_column[lane]]).tolist():
                v = everything[i]
                if isinstance(v, Landmark):
                    continue
                s_v, lat_v = _coordinates(v, lane)
                if lane.on_lane(v.position, s_v, lat_v, margin=1):
                    bucket.append((i, v, s_v))
        return bucket

    def locate(self, vehicles: list[FastVehicle]) -> None:
        """The closest-lane search of ``vehicles`` after they moved, with the bounds of all of them
        on all lanes computed together (``FastVehicle.locate``)."""
        if not vehicles:
            return
        table = self.lane_table()
        xy = np.array([v.position for v in vehicles], dtype=float)
        for v, row in zip(vehicles, self._lane_bounds.distance(xy).tolist()):
            v.locate(table, row)

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """``JoinedLanesRoad.neighbour_vehicles``: the kernels' search on fresh arrays
        (``Traffic.neighbours``), else from the buckets of the joined lanes.

        The stock search visits every object in list order, places it on the first joined lane
        it is on and keeps the nearest ahead (the last of equals) and behind (the first of
        equals). Here each object also goes to the first bucket, in link order, that holds it,
        and the candidates are visited in list order, so the same comparisons pick the same
        vehicles; objects on none of the lanes could not have been picked."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        traffic = self.fresh_traffic()
        if traffic is not None:
            found = traffic.neighbours(vehicle, lane_index)
            if found is not None:
                return found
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
        order, skipping pairs for which it changes nothing: those that the pre-check of
        ``RoadObject._is_colliding`` rejects (farther apart than half their diagonals plus
        ``speed * dt`` of the first; distances vectorised here, ``MARGIN`` covering their
        rounding), and those that ``_apart`` proves ``utils.are_polygons_intersecting`` will find
        neither intersecting nor about to intersect."""
        self.moved()
        vehicles, objects = self._vehicles, self.objects
        self.locating = []
        try:
            for vehicle in vehicles:
                vehicle.step(dt)
        finally:
            moved, self.locating = self.locating, None
        self.moved()
        self.locate(moved)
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
        boxes: dict[int, tuple[float, ...]] = {}
        for i, j in np.argwhere(np.triu(close, k=1)).tolist():
            a = boxes.get(i) or boxes.setdefault(i, _box(everything[i], dt))
            b = boxes.get(j) or boxes.setdefault(j, _box(everything[j], dt))
            if not _apart(a, b):
                vehicles[i].handle_collisions(everything[j], dt)


class FastPriorityRoad(FastRoad, PriorityRoad):
    """``PriorityRoad`` on the fast engine: regulation as ``RegulatedRoad.step`` does it, with
    the kernels' predictions and filters in the conflict test and in the loop over pairs."""

    _conflicts: Conflicts | None = None  # while the kernels' regulation runs

    def _regulation(self, traffic: Traffic, dt: float) -> Any:
        """``RegulatedRoad.step``'s regulation: highway-env's ``enforce_road_rules`` on the vehicle
        objects, its conflict test fed by the kernels' predictions (``Traffic.conflicts``)."""

        def regulate() -> None:
            self.steps += 1
            if self.steps % int(1 / dt / self.REGULATION_FREQUENCY) == 0:
                traffic.scatter()
                self._conflicts = traffic.conflicts(self.CONFLICT_HORIZON, 0.25)
                try:
                    self.enforce_road_rules()
                finally:
                    self._conflicts = None
                traffic.gather_target_speeds()

        return regulate

    def enforce_road_rules(self) -> None:
        """``RegulatedRoad.enforce_road_rules`` line by line. During the kernels' regulation its
        loop over pairs visits only those that ``Traffic.conflicts`` left candidate times for,
        in the same order: for every other pair the conflict test is false, and the loop changes
        only target speeds, which the predictions do not read."""
        conflicts, vehicles = self._conflicts, self.vehicles
        if conflicts is None or conflicts.rows != {id(v): i for i, v in enumerate(vehicles)}:
            PriorityRoad.enforce_road_rules(self)
            return
        for v in vehicles:
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = v.lane.speed_limit
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        for i, j in sorted(conflicts.candidates):
            if self.is_conflict_possible(vehicles[i], vehicles[j]):
                yielding_vehicle = self.respect_priorities(vehicles[i], vehicles[j])
                if (yielding_vehicle is not None
                        and isinstance(yielding_vehicle, ControlledVehicle)
                        and not isinstance(yielding_vehicle, MDPVehicle)):
                    yielding_vehicle.color = self.YIELDING_COLOR
                    yielding_vehicle.target_speed = 0
                    yielding_vehicle.is_yielding = True
                    yielding_vehicle.yield_timer = 0

    def step(self, dt: float) -> None:
        """``RegulatedRoad.step``'s regulation, then ``FastRoad.step`` (``Road.step``)."""
        self.steps += 1
        if self.steps % int(1 / dt / self.REGULATION_FREQUENCY) == 0:
            self.enforce_road_rules()
        FastRoad.step(self, dt)

    def is_conflict_possible(self, v1: Any, v2: Any,
                             horizon: float = PriorityRoad.CONFLICT_HORIZON,
                             step: float = 0.25) -> bool | None:
        """``RegulatedRoad.is_conflict_possible``, from the kernels' predictions during their
        regulation (``_regulation``); else the same predictions (memoised) and, at each time in
        order, the same distance pre-check and rectangle test, at the times the kernels' filter
        leaves (``kernels.pair_candidates``: it skips a time only where both tests must be false,
        and answers true only where both must be true, each by ``MARGIN``)."""
        if (self._conflicts is not None and horizon == self.CONFLICT_HORIZON
                and step == 0.25):
            return self._conflicts.possible(v1, v2)
        if not (isinstance(v1, FastVehicle) and isinstance(v2, FastVehicle)):
            return PriorityRoad.is_conflict_possible(v1, v2, horizon, step)
        times = np.arange(step, horizon, step)
        x1, y1, h1 = v1.prediction(times)
        x2, y2, h2 = v2.prediction(times)
        out = np.empty(len(times), dtype=np.int64)
        count = K.pair_candidates(x1, y1, h1, x2, y2, h2, float(v1.LENGTH),
                                  1.5 * v1.LENGTH, 0.9 * v1.WIDTH, 1.5 * v2.LENGTH,
                                  0.9 * v2.WIDTH, out)
        for t in out[:count].tolist():
            if t < 0:
                return True
            position_1 = np.array([float(x1[t]), float(y1[t])])
            position_2 = np.array([float(x2[t]), float(y2[t])])
            if np.linalg.norm(position_2 - position_1) > v1.LENGTH:
                continue
            if utils.rotated_rectangles_intersect(
                    (position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, float(h1[t])),
                    (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, float(h2[t]))):
                return True
        return None


def _box(obj: Any, dt: float) -> tuple[float, ...]:
    """Centre, heading cosine and sine, half length and width, and ``velocity * dt`` of ``obj``'s
    rectangle (``RoadObject.polygon``), in plain floats."""
    x, y = float(obj.position[0]), float(obj.position[1])
    c, s = math.cos(obj.heading), math.sin(obj.heading)
    speed = float(obj.speed)
    return x, y, c, s, obj.LENGTH / 2, obj.WIDTH / 2, speed * c * dt, speed * s * dt


def _apart(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Whether ``utils.are_polygons_intersecting`` (separating axes: the edge normals of both
    rectangles) must return neither intersecting nor will-intersect: on one of those axes the
    gap between the projections, less the projected relative displacement by which the swept
    interval can grow, exceeds ``MARGIN``. highway-env then sets both flags false on that axis
    and never sets them back, so ``handle_collisions`` does nothing."""
    xa, ya, ca, sa, la, wa, dxa, dya = a
    xb, yb, cb, sb, lb, wb, dxb, dyb = b
    dx, dy, vx, vy = xa - xb, ya - yb, dxa - dxb, dya - dyb
    for nx, ny in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        reach_a = la * abs(ca * nx + sa * ny) + wa * abs(ca * ny - sa * nx)
        reach_b = lb * abs(cb * nx + sb * ny) + wb * abs(cb * ny - sb * nx)
        gap = abs(dx * nx + dy * ny) - reach_a - reach_b - abs(vx * nx + vy * ny)
        if gap > MARGIN:
            return True
    return False


FAST_ROADS: dict[type[Road], type[Road]] = {JoinedLanesRoad: FastRoad,
                                            PriorityRoad: FastPriorityRoad}


class FastHighwayBackend(HighwayBackend):
    """``HighwayBackend`` with the fast vehicles and the fast version of the scene's road."""

    agent_class = FastCommandVehicle
    background_class: type[IDMVehicle] = FastBackgroundVehicle

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.road_class = FAST_ROADS[self.road_class or self.scene.road_class]

    def reset(self, seed: int) -> None:
        super().reset(seed)
        self.road.adopt()  # the drivers are configured now: the arrays read them
