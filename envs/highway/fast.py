"""The fast highway-env engine: the stock backend's roads and vehicles, computing the same numbers
with less work. Selected by the scenario field ``engine: fast`` (the default; ``stock`` is
``HighwayBackend`` as it is).

The frames run on compiled kernels: ``FastRoad.simulate`` steps the road's vehicles as arrays
(``envs.highway.traffic``, ``envs.highway.kernels``), highway-env's arithmetic line by line with
numpy's own transcendental functions called once per frame for all vehicles. Between frames the
vehicle objects are the state again, and while nothing has moved them the arrays answer the
expert's and the snapshot's questions too (neighbours, lane coordinates, IDM, MOBIL). Where the
kernels do not model a road (another lane or vehicle class, a machine whose numpy they do not
reproduce or a highway-env they were not checked against: ``traffic.calibrated``), the road steps
in Python with the levers below, which serve the expert and ``road.act()``/``road.step()`` callers
as well. This module holds the roads and the backend; the vehicles' levers are in
``envs.highway.fast_vehicles``.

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
from highway_env.vehicle.objects import Landmark

from roadmimic.envs.highway import kernels as K
from roadmimic.envs.highway.backend import HighwayBackend
from roadmimic.envs.highway.fast_vehicles import (
    FastBackgroundVehicle,
    FastCommandVehicle,
    FastRoadBase,
    FastVehicle,
    coordinates_on,
)
from roadmimic.envs.highway.kernels import MARGIN
from roadmimic.envs.highway.scenes import JoinedLanesRoad, PriorityRoad, RouteNetwork
from roadmimic.envs.highway.traffic import Conflicts, Lanes, Traffic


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


class FastRoad(FastRoadBase, JoinedLanesRoad):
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
                s_v, lat_v = coordinates_on(v, lane)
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
        s = coordinates_on(vehicle, links[0][0])[0]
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
        rounding), and those that ``kernels.apart`` proves ``utils.are_polygons_intersecting``
        will find neither intersecting nor about to intersect."""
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
            xa, ya, ca, sa, la, wa, dxa, dya = boxes.get(i) or boxes.setdefault(
                i, _box(everything[i], dt))
            xb, yb, cb, sb, lb, wb, dxb, dyb = boxes.get(j) or boxes.setdefault(
                j, _box(everything[j], dt))
            if not K.apart(xa - xb, ya - yb, dxa - dxb, dya - dyb, ca, sa, la, wa, cb, sb, lb,
                           wb):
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
