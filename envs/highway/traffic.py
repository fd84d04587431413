"""A fast road's vehicles as arrays, stepped frame by frame by the compiled kernels
(``envs.highway.kernels``), with the numpy calls the kernels leave out made here for all vehicles at
once.

``FastRoad.simulate`` reads the vehicles into the arrays (``gather``), runs the frames and writes
the result back (``scatter``): between two ``simulate`` calls the vehicle objects are the state, as
in stock highway-env, and everything else (the expert, snapshots, the scenes) reads them. While
nothing has moved them since (``Traffic.fresh``), the arrays equal them: they answer neighbour,
coordinate and IDM/MOBIL questions on the kernels, and the next ``gather`` reads only the agents'
commands. Inside a frame, what happens rarely or needs highway-env's own objects runs on the
objects, with the arrays written back before and read after: ``RoadNetwork.next_lane`` where a
target lane ends, ``RegulatedRoad.enforce_road_rules`` on priority roads (its conflict test on the
kernels' predictions), and ``handle_collisions`` for the pairs the broad phase cannot rule out.

A road whose lanes, vehicles or objects the kernels do not model (``Traffic.build``,
``Traffic.bind``), or a machine on which the kernels' arithmetic does not reproduce numpy's
(``calibrated``), runs the Python engine instead.
"""

from __future__ import annotations

import functools
import operator
import re
import warnings
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from roadmimic.envs.highway import kernels as K

_KINDS = {StraightLane: K.STRAIGHT, SineLane: K.SINE, CircularLane: K.CIRCULAR}

# CAR fields read from the highway-env attribute of the same meaning (IDMVehicle,
# ControlledVehicle and Vehicle constants; apply_driver shadows some per vehicle)
_CONSTANT_FIELDS = ("comfort_acc_max", "comfort_acc_min", "distance_wanted", "time_wanted",
                    "delta", "politeness", "min_acc_gain", "max_braking_imposed", "acc_max",
                    "max_steering", "kp_lateral", "kp_heading", "tau_pursuit",
                    "lane_change_delay", "max_speed", "min_speed", "length", "width",
                    "diagonal", "lane_change", "kind", "sim_step")
_ATTRIBUTES = operator.attrgetter(
    "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "DISTANCE_WANTED", "TIME_WANTED", "DELTA",
    "POLITENESS", "LANE_CHANGE_MIN_ACC_GAIN", "LANE_CHANGE_MAX_BRAKING_IMPOSED", "ACC_MAX",
    "MAX_STEERING_ANGLE", "KP_LATERAL", "KP_HEADING", "TAU_PURSUIT", "LANE_CHANGE_DELAY",
    "MAX_SPEED", "MIN_SPEED", "LENGTH", "WIDTH", "diagonal", "enable_lane_change")
_STATE_FIELDS = ("x", "y", "heading", "speed", "timer", "target_speed", "steering",
                 "acceleration", "lane", "target", "crashed", "has_impact", "impact_x",
                 "impact_y", "route_lane", "has_route", "command_acc", "command_lat",
                 "delta_group")


def _constants(v: Any, agent: bool) -> tuple:
    if agent:
        kind = K.AGENT_STEER if v.mode == "accel_steer" else K.AGENT_LANE
        return (*_ATTRIBUTES(v), kind, v.sim_step)
    return (*_ATTRIBUTES(v), K.BACKGROUND, 1.0)


def _state(v: Any, agent: bool, row: dict, deltas: dict[float, int]) -> tuple:
    position, action, impact, route = v.position, v.action, v.impact, v.route
    command = v.command if agent else (0.0, 0.0)
    return (position[0], position[1], v.heading, v.speed, v.timer, v.target_speed,
            action["steering"], action["acceleration"], row[v.lane_index],
            row[v.target_lane_index], v.crashed, impact is not None,
            impact[0] if impact is not None else 0.0, impact[1] if impact is not None else 0.0,
            _route_lane(route), bool(route), command[0], command[1],
            deltas.setdefault(v.DELTA, len(deltas)))


def _route_lane(route: list | None) -> int:
    """``IDMVehicle.mobil``'s ``route[0][2]`` if ``route and route[0][2] is not None``, else -1."""
    return int(route[0][2]) if route and route[0][2] is not None else -1


# The highway-env releases the kernels were checked against (their line-by-line copies of its
# arithmetic, `roadmimic perf identity` and tests/test_fast_*.py all passing); pyproject.toml pins
# the same range. Patch releases of the checked one are taken as fixes that keep its arithmetic;
# a new minor release moves the bound only once those checks pass on it.
HIGHWAY_ENV_CHECKED = ">=1.12.2,<1.13"
_CHECKED_FROM, _CHECKED_BEFORE = (tuple(int(part) for part in bound.lstrip("<>=").split("."))
                                  for bound in HIGHWAY_ENV_CHECKED.split(","))


def highway_env_version() -> str:
    """The version of the highway-env this process imports."""
    import highway_env

    return str(getattr(highway_env, "__version__", "unknown"))


def checked_version(version: str) -> bool:
    """Whether ``version`` is in ``HIGHWAY_ENV_CHECKED``; a pre-release or local build (anything
    but plain release numbers) never is."""
    if not re.fullmatch(r"[0-9]+(\.[0-9]+)*", version):
        return False
    release = tuple(int(part) for part in version.split("."))
    return _CHECKED_FROM <= release < _CHECKED_BEFORE


@functools.cache
def refusal() -> str | None:
    """Why this process runs the Python engine instead of the kernels, or ``None`` where the
    kernels may run: a highway-env outside ``HIGHWAY_ENV_CHECKED``, or a machine on which the
    kernels do not reproduce numpy (``_reproduces_numpy``) or highway-env's collisions
    (``_collisions_agree``). Checked once per process; a refusal is also a warning, since the
    Python engine gives the same results much more slowly."""
    version = highway_env_version()
    rng = np.random.default_rng(0)  # one stream: the collision pairs follow the numbers
    reason = None
    if not checked_version(version):
        reason = (f"highway-env {version} is not a version the kernels were checked against "
                  f"(highway-env{HIGHWAY_ENV_CHECKED})")
    elif not _reproduces_numpy(rng):
        reason = "the kernels' arithmetic does not reproduce numpy's on this machine"
    elif not _collisions_agree(rng):
        reason = "the kernels' collisions do not reproduce highway-env's on this machine"
    if reason is not None:
        warnings.warn(f"the fast highway-env engine runs in Python, not on its kernels: {reason}",
                      RuntimeWarning, stacklevel=2)
    return reason


def calibrated() -> bool:
    """Whether the kernels may run in this process (``refusal``)."""
    return refusal() is None


def _reproduces_numpy(rng: np.random.Generator) -> bool:
    """Whether the kernels' arithmetic gives numpy's doubles on this machine: ``dot2`` against
    ``np.dot`` (numpy's BLAS may not fuse), the C library's ``cos``/``sin`` against numpy's,
    ``wrap_to_pi``'s ``%`` against numpy's ``remainder``, ``np.power(x, 2)`` against ``x * x``, and
    each numpy function the stages call on arrays against its scalar call."""
    a = np.concatenate([rng.uniform(-1e3, 1e3, (400, 2)), np.round(rng.uniform(-50, 50, (50, 2))),
                        [[0.0, -0.0], [-0.0, 0.0], [1e-300, 3.0]]])
    b = np.concatenate([rng.uniform(-1, 1, (400, 2)), [[1.0, 0.0]] * 25, [[-0.0, 1.0]] * 25,
                        [[0.5, -0.5], [1.0, 1.0], [2.0, 1e-300]]])
    x = rng.uniform(-40, 40, 400)
    if any(np.dot(p, q).tobytes() != np.float64(K.dot2(p[0], p[1], q[0], q[1])).tobytes()
           for p, q in zip(a, b)):
        return False
    cos_sin = K.cos_sin(x)
    if not (np.array_equal(cos_sin[0], np.cos(x)) and np.array_equal(cos_sin[1], np.sin(x))):
        return False
    if any(K.wrap_to_pi(v) != ((np.float64(v) + np.pi) % (2 * np.pi)) - np.pi for v in x):
        return False
    u = rng.uniform(-1, 1, 200)
    checks = [(np.arctan, (x,)), (np.tan, (u,)), (np.arcsin, (u,)), (np.arctan2, (x[:200], u)),
              (np.power, (np.abs(x), 4.0)), (np.power, (np.abs(u), 2))]
    for f, args in checks:
        batch = f(*args)
        scalars = [f(*(float(arg[i]) if isinstance(arg, np.ndarray) else arg for arg in args))
                   for i in range(len(batch))]
        if np.asarray(scalars).tobytes() != batch.tobytes():
            return False
    return bool(np.array_equal(np.power(u, 2), u * u))


def _collisions_agree(rng: np.random.Generator) -> bool:
    """``kernels.collide`` against ``RoadObject.handle_collisions`` on pairs of rectangles close
    enough to touch (numpy's GEMM in ``polygon``, ``gemm2``)."""
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.kinematics import Vehicle

    road = Road(RoadNetwork.straight_road_network(1))
    cars, pairs = np.zeros(2, dtype=K.CAR), np.array([[0, 1]])
    flags = np.ones((2, 3), dtype=np.bool_)
    for _ in range(300):
        a, b = (Vehicle(road, rng.uniform(-4, 4, 2), rng.uniform(-4, 4), rng.uniform(0, 30))
                for _ in range(2))
        for v, car in zip((a, b), cars):
            car["x"], car["y"], car["heading"], car["speed"] = *v.position, v.heading, v.speed
            car["length"], car["width"], car["diagonal"] = v.LENGTH, v.WIDTH, v.diagonal
            car["crashed"] = car["has_impact"] = False
        a.handle_collisions(b, 0.1)
        K.collide(cars, pairs, 1, 0.1, flags, np.zeros(2, dtype=np.bool_))
        for v, car in zip((a, b), cars):
            impact = (car["impact_x"], car["impact_y"]) if car["has_impact"] else None
            if bool(car["crashed"]) != v.crashed or (impact is None) != (v.impact is None) \
                    or (impact is not None and np.asarray(impact).tobytes()
                        != np.asarray(v.impact, dtype=float).tobytes()):
                return False
    return True


class Lanes:
    """A road network's lanes as ``kernels.LANE`` rows, in ``get_closest_lane_index``'s order
    (``of``), and the closest-lane search of one position on them (``closest``)."""

    def __init__(self, table: list[tuple[tuple, Any]], lanes: np.ndarray, centers: np.ndarray,
                 n_sine: int, roads: dict[tuple[str, str], int], road_rows: np.ndarray):
        self.indices = [index for index, _ in table]
        self.objects = [lane for _, lane in table]
        self.row = {index: k for k, index in enumerate(self.indices)}  # by lane index
        self.lane_row = {id(lane): k for k, lane in enumerate(self.objects)}  # by lane
        self.lanes, self.centers, self.n_sine = lanes, centers, n_sine
        self.roads, self.road_rows = roads, road_rows  # road ids; first row and lane count
        self._probe = np.zeros(1, dtype=K.CAR)
        self._probe_cs = np.zeros((1, len(lanes)))
        self._probe_cl = np.zeros((1, len(lanes)))
        self._probe_slopes = np.zeros((1, n_sine))
        self._probe_atan = np.zeros((1, n_sine))

    @classmethod
    def of(cls, network: Any) -> Lanes | None:
        """The rows of ``network``'s lanes, or ``None`` if a lane is of a kind the kernels do
        not model (only highway-env's straight, sine and circular lanes, not subclasses) or the
        kernels do not reproduce numpy here (``calibrated``)."""
        graph = network.graph
        table = [((_from, _to, _id), lane) for _from, tos in graph.items()
                 for _to, lanes in tos.items() for _id, lane in enumerate(lanes)]
        if any(type(lane) not in _KINDS for _, lane in table) or not calibrated():
            return None
        nodes: dict[str, int] = {}
        roads: dict[tuple[str, str], int] = {}
        centers: dict[tuple[float, float], int] = {}
        lanes = np.zeros(len(table), dtype=K.LANE)
        n_sine = 0
        for k, ((_from, _to, _id), lane) in enumerate(table):
            row = lanes[k]
            kind = row["kind"] = _KINDS[type(lane)]
            row["origin"] = nodes.setdefault(_from, len(nodes))
            row["destination"] = nodes.setdefault(_to, len(nodes))
            row["road"] = roads.setdefault((_from, _to), len(roads))
            row["id"] = _id
            count = len(graph[_from][_to])
            row["left"] = k - 1 if _id > 0 else -1  # lanes of a road are consecutive rows
            row["right"] = k + 1 if _id < count - 1 else -1
            row["forbidden"] = bool(lane.forbidden)
            row["dead_end"] = _to not in graph  # RoadNetwork.next_lane: KeyError
            row["has_limit"] = lane.speed_limit is not None
            row["speed_limit"] = lane.speed_limit if lane.speed_limit is not None else 0.0
            row["length"], row["width"] = lane.length, lane.width
            row["vehicle_length"] = lane.VEHICLE_LENGTH
            row["center"] = row["sine"] = -1
            if kind == K.CIRCULAR:
                row["cx"], row["cy"] = lane.center
                row["center"] = centers.setdefault((float(lane.center[0]),
                                                    float(lane.center[1])), len(centers))
                row["radius"], row["start_phase"] = lane.radius, lane.start_phase
                row["orientation"] = lane.direction
            else:
                row["sx"], row["sy"] = lane.start
                row["ux"], row["uy"] = lane.direction
                row["nx"], row["ny"] = lane.direction_lateral
                row["heading"] = lane.heading
                if kind == K.SINE:
                    row["amplitude"], row["pulsation"] = lane.amplitude, lane.pulsation
                    row["phase"] = lane.phase
                    row["sine"] = n_sine
                    n_sine += 1
        road_rows = np.zeros((len(roads), 2), dtype=np.int64)
        for k in range(len(table) - 1, -1, -1):
            (_from, _to, _), _ = table[k]
            road_rows[lanes[k]["road"]] = k, len(graph[_from][_to])
        return cls(table, lanes, np.array(list(centers), dtype=float).reshape(-1, 2), n_sine,
                   roads, road_rows)

    def links(self, road: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``road._links`` of every lane as CSR arrays (row pointers, lane rows, offsets); they
        depend on the geometry only, so they are computed once per geometry."""
        key = (tuple(self.indices), self.lanes.tobytes())
        links = _LINKS.get(key)
        if links is None:
            found = [road._links(index) for index in self.indices]
            lane_row = self.lane_row
            links = _LINKS[key] = (
                np.cumsum([0] + [len(ln) for ln in found]).astype(np.int64),
                np.array([lane_row[id(lane)] for ln in found for lane, _ in ln], dtype=np.int64),
                np.array([offset for ln in found for _, offset in ln], dtype=float))
            while len(_LINKS) > 32:
                del _LINKS[next(iter(_LINKS))]
        return links

    def closest(self, position: np.ndarray, heading: float) -> tuple:
        """``RoadNetwork.get_closest_lane_index(position, heading)`` (``kernels.locate``)."""
        probe = self._probe
        probe[0]["x"], probe[0]["y"], probe[0]["heading"] = position[0], position[1], heading
        phi = np.arctan2(position[1] - self.centers[:, 1], position[0] - self.centers[:, 0])
        K.coordinates(self.lanes, probe, phi.reshape(1, -1), 0, 1, self._probe_cs,
                      self._probe_cl, self._probe_slopes)
        if self.n_sine:
            np.arctan(self._probe_slopes, out=self._probe_atan)
        K.locate(self.lanes, probe, 1, self._probe_cs, self._probe_cl, self._probe_atan)
        return self.indices[probe[0]["lane"]]


_LINKS: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # Lanes.links, by geometry


class Traffic:
    """The arrays of one road (``Lanes`` for its lanes; ``kernels.CAR`` rows for its vehicles,
    then its objects) and the frame (``frame``) as highway-env computes it."""

    def __init__(self, road: Any, lanes: Lanes, background_class: type, agent_class: type):
        self.road = road
        self.background_class, self.agent_class = background_class, agent_class
        self.roads, self.road_rows = lanes.roads, lanes.road_rows
        self.lane_indices, self.lane_objects = lanes.indices, lanes.objects
        self.row, self.lane_row = lanes.row, lanes.lane_row
        self.lanes, self.centers, self.n_sine = lanes.lanes, lanes.centers, lanes.n_sine
        self.links = lanes.links(road)
        self.vehicles: list = []
        self.objects: list = []
        self.deltas: list[float] = []  # the DELTA of each group of powers
        self._powers_fresh = False  # expert_powers: the powers are those of the state now

    @classmethod
    def build(cls, road: Any, background_class: type, agent_class: type) -> Traffic | None:
        """The arrays of ``road``, or ``None`` where ``Lanes.of`` cannot model its lanes. The
        kernels model vehicles of exactly ``background_class`` (``BackgroundVehicle``'s
        behaviour) and ``agent_class`` (``CommandVehicle``'s)."""
        lanes = Lanes.of(road.network)
        return None if lanes is None else cls(road, lanes, background_class, agent_class)

    # --- binding vehicles and objects to rows -------------------------------------------------

    def bind(self, vehicles: list, objects: list) -> bool:
        """Rows for ``vehicles`` (then ``objects``, whose rows do not change); ``False`` if one of
        them is not of a class the kernels model. Rebinding the same vehicles keeps the rows."""
        if (len(vehicles) == len(self.vehicles) and len(objects) == len(self.objects)
                and all(map(operator.is_, vehicles, self.vehicles))
                and all(map(operator.is_, objects, self.objects))):
            return True
        kinds = (self.background_class, self.agent_class)
        if any(type(v) not in kinds for v in vehicles):
            return False
        if any(isinstance(o, Vehicle) for o in objects):
            return False
        self.vehicles, self.objects = list(vehicles), list(objects)
        self.everything = self.vehicles + self.objects
        self.rows = {id(v): i for i, v in enumerate(self.everything)}
        self._fresh = None
        n, e = len(vehicles), len(vehicles) + len(objects)
        self.cars = np.zeros(e, dtype=K.CAR)
        self.cs = np.zeros((e, len(self.lanes)))
        self.cl = np.zeros((e, len(self.lanes)))
        self.phi = np.zeros((e, len(self.centers)))
        self.slopes = np.zeros((e, self.n_sine))
        self.sine_atan = np.zeros((e, self.n_sine))
        self._allocate(n)
        cars = self.cars
        for j, o in enumerate(objects, start=n):
            car = cars[j]
            car["kind"] = K.LANDMARK if isinstance(o, Landmark) else K.OBSTACLE
            car["lane"] = self.row[o.lane_index] if o.lane_index is not None else -1
            car["x"], car["y"] = o.position
            car["heading"], car["speed"] = o.heading, o.speed
            car["length"], car["width"], car["diagonal"] = o.LENGTH, o.WIDTH, o.diagonal
        if objects:  # objects do not move: their coordinates once
            xy = np.array([o.position for o in objects], dtype=float)
            self.phi[n:] = np.arctan2(xy[:, 1:] - self.centers[:, 1],
                                      xy[:, :1] - self.centers[:, 0])
            K.coordinates(self.lanes, cars, self.phi, n, e, self.cs, self.cl, self.slopes)
        return True

    def _allocate(self, n: int) -> None:
        """Scratch arrays for ``n`` vehicles."""
        self.n = n
        self.agents = [i for i, v in enumerate(self.vehicles) if type(v) is self.agent_class]
        self.dx = np.zeros((n, len(self.centers)))
        self.dy = np.zeros((n, len(self.centers)))
        for name in ("bases", "betas", "slopes1", "atan1", "asin1", "heading_commands", "asin2",
                     "slips", "angles", "steerings", "scratch"):
            setattr(self, name, np.zeros(n))
        self.steers = np.zeros(n, dtype=np.bool_)
        self.ends = np.zeros(n, dtype=np.int64)
        self.pairs = np.zeros((max(4 * len(self.cars), 16), 2), dtype=np.int64)
        self.routes = np.zeros((n, 1, 2), dtype=np.int64)
        self.route_lengths = np.zeros(n, dtype=np.int64)
        self.powers = np.zeros((len(self.deltas), n))

    def keep(self, vehicles: list) -> None:
        """The road's vehicle list was replaced by ``vehicles``: if they are some of the bound ones
        in the same order (vehicles removed), drop the others' rows and stay fresh; else unbind."""
        bound = self.vehicles
        if len(vehicles) == len(bound) and all(map(operator.is_, vehicles, bound)):
            self.mark_fresh()
            return
        rows, i = [], 0
        for v in vehicles:
            while i < len(bound) and bound[i] is not v:
                i += 1
            if i == len(bound):
                self.vehicles = []  # not a subsequence: bind anew
                self._fresh = None
                return
            rows.append(i)
            i += 1
        n = len(self.vehicles)
        keep = np.array(rows + list(range(n, len(self.cars))), dtype=np.int64)
        self.vehicles = list(vehicles)
        self.everything = self.vehicles + self.objects
        self.rows = {id(v): i for i, v in enumerate(self.everything)}
        for name in ("cars", "cs", "cl", "phi", "slopes", "sine_atan"):
            setattr(self, name, getattr(self, name)[keep])
        dx, dy = self.dx[rows], self.dy[rows]
        self._allocate(len(rows))
        self.dx, self.dy = dx, dy
        self.mark_fresh()

    # --- objects <-> arrays -------------------------------------------------------------------

    def fresh(self) -> bool:
        """Whether the rows are the vehicles' state: nothing moved them (``FastRoad.moved``) or
        changed the road's vehicle list since the last ``scatter``."""
        road = self.road
        return self._fresh == (road._epoch, id(road._vehicles), road._vehicles.version)

    def mark_fresh(self) -> None:
        """The rows are the vehicles' state (after ``scatter``, or a ``gather`` of everything)."""
        road = self.road
        self._fresh = (road._epoch, id(road._vehicles), road._vehicles.version)
        self._powers_fresh = False

    def gather(self) -> None:
        """Read the vehicles into their rows: all of their state and constants, or, while the rows
        are ``fresh``, only what the backend sets between frames (the agents' commands and target
        lanes, ``CommandVehicle.set_command``)."""
        cars, row = self.cars, self.row
        if self.fresh():
            for i in self.agents:
                v, car = self.vehicles[i], cars[i]
                car["target"] = row[v.target_lane_index]
                car["command_acc"], car["command_lat"] = v.command
            return
        n = self.n
        deltas: dict[float, int] = {}
        agent = [type(v) is self.agent_class for v in self.vehicles]
        for field, column in zip(_CONSTANT_FIELDS, zip(*map(_constants, self.vehicles, agent))):
            cars[field][:n] = column
        for field, column in zip(_STATE_FIELDS, zip(*[_state(v, a, row, deltas)
                                                      for v, a in zip(self.vehicles, agent)])):
            cars[field][:n] = column
        if list(deltas) != self.deltas:
            self.deltas = list(deltas)
            self.powers = np.zeros((len(deltas), n))
        if len(self.centers):  # RoadObject position less each circle centre (for arctan2)
            np.subtract(cars["x"][:n, None], self.centers[:, 0], out=self.dx)
            np.subtract(cars["y"][:n, None], self.centers[:, 1], out=self.dy)
        self._coordinates()

    def scatter(self) -> None:
        """Write the rows back to the vehicles (position in place, as ``Vehicle.step`` does)."""
        fields = ["x", "y", "heading", "speed", "lane", "target", "timer", "crashed",
                  "has_impact", "impact_x", "impact_y", "steering", "acceleration"]
        indices, lanes, n = self.lane_indices, self.lane_objects, self.n
        rows = self.cars["lane"][:n]
        own = zip(self.cs[np.arange(n), rows].tolist(), self.cl[np.arange(n), rows].tolist())
        for v, (x, y, heading, speed, lane, target, timer, crashed, has_impact, ix, iy, steering,
                acc), coordinates in zip(self.vehicles, self.cars[:n][fields].tolist(), own):
            position = v.position
            position[0] = x
            position[1] = y
            v.heading, v.speed, v.timer, v.crashed = heading, speed, timer, crashed
            v.lane_index, v.lane, v.target_lane_index = indices[lane], lanes[lane], indices[target]
            v.impact = np.array([ix, iy]) if has_impact else None
            action = v.action
            action["steering"], action["acceleration"] = steering, acc
            v._memo = {lanes[lane]: coordinates}  # FastVehicle.lane_coordinates on its lane
        self.road.moved()
        self.mark_fresh()

    def gather_target_speeds(self) -> None:
        self.cars["target_speed"][:self.n] = [v.target_speed for v in self.vehicles]

    # --- queries on fresh rows (the expert, snapshots) ----------------------------------------

    def neighbours(self, vehicle: Any, lane_index: tuple) -> tuple[Any, Any] | None:
        """``JoinedLanesRoad.neighbour_vehicles(vehicle, lane_index)`` (``kernels.neighbours``),
        or ``None`` if ``vehicle`` or the lane has no row."""
        i, k = self.rows.get(id(vehicle)), self.row.get(lane_index)
        if i is None or k is None:
            return None
        link_ptr, link_lane, link_offset = self.links
        front, rear = K.neighbours(self.lanes, self.cars, self.cs, self.cl, link_ptr, link_lane,
                                   link_offset, i, k)
        everything = self.everything
        return (everything[front] if front >= 0 else None,
                everything[rear] if rear >= 0 else None)

    def lane_neighbours(self, vehicle: Any) -> tuple[float, ...] | None:
        """``features.lane_neighbours(vehicle)`` (``kernels.lane_neighbours``), or ``None`` if
        ``vehicle`` has no row or the kernel leaves it to Python."""
        i = self.rows.get(id(vehicle))
        if i is None:
            return None
        out = np.empty(24)
        link_ptr, link_lane, link_offset = self.links
        if not K.lane_neighbours(self.lanes, self.cars, self.cs, self.cl, link_ptr, link_lane,
                                 link_offset, self.road_rows, i, out):
            return None
        return tuple(out.tolist())

    def coordinates(self, obj: Any, lane: Any) -> tuple[float, float] | None:
        """``lane.local_coordinates(obj.position)``, or ``None`` without a row."""
        i, k = self.rows.get(id(obj)), self.lane_row.get(id(lane))
        if i is None or k is None:
            return None
        return float(self.cs[i, k]), float(self.cl[i, k])

    # --- the frame ----------------------------------------------------------------------------

    def _coordinates(self) -> None:
        """Every vehicle's coordinates on every lane, with ``np.arctan2`` for the circles."""
        n = self.n
        if len(self.centers):
            np.arctan2(self.dy, self.dx, out=self.phi[:n])
        K.coordinates(self.lanes, self.cars, self.phi, 0, n, self.cs, self.cl, self.slopes)

    def expert_powers(self) -> np.ndarray:
        """``idm_powers`` of the vehicles' state now, computed once after each ``scatter``."""
        if not self._powers_fresh:
            self.idm_powers()
            self._powers_fresh = True
        return self.powers

    def idm_powers(self) -> np.ndarray:
        """``powers[g, e]``: IDM's ``np.power(max(speed, 0) / abs(not_zero(target_speed)), DELTA)``
        for vehicle ``e`` as the ego and the DELTA of group ``g`` (``kernels.acceleration``)."""
        K.free_road_bases(self.lanes, self.cars, self.n, self.bases)
        for g, delta in enumerate(self.deltas):
            np.power(self.bases, delta, out=self.powers[g])
        return self.powers

    def frame(self, dt: float, regulate: Any = None) -> None:
        """``road.act(); road.step(dt)`` (``regulate``: what ``road.step`` does before the vehicles
        move, ``RegulatedRoad``'s rules)."""
        lanes, cars, n, cs, cl = self.lanes, self.cars, self.n, self.cs, self.cl
        if n == 0:
            return
        # act
        self.idm_powers()
        ends = K.follow(lanes, cars, n, cs, self.ends)
        if ends:
            self._next_lanes(ends)
        K.act(lanes, cars, n, cs, cl, self.links, self.powers, self.slopes1, self.asin1,
              self.steers)
        np.arctan(self.slopes1, out=self.atan1)
        np.arcsin(self.asin1, out=self.heading_commands)
        K.steer_heading(lanes, cars, n, cs, self.steers, self.atan1, self.heading_commands,
                        self.asin2)
        np.arcsin(self.asin2, out=self.slips)
        np.tan(self.slips, out=self.scratch)
        np.multiply(self.scratch, 2, out=self.scratch)
        np.arctan(self.scratch, out=self.angles)
        K.steer_finish(cars, n, self.steers, self.angles, self.steerings)
        # step
        if regulate is not None:
            regulate()
        np.tan(self.steerings, out=self.scratch)
        np.multiply(self.scratch, 1 / 2, out=self.scratch)
        np.arctan(self.scratch, out=self.betas)
        K.move(cars, n, dt, self.betas, self.centers, self.dx, self.dy)
        self._coordinates()
        if self.n_sine:
            np.arctan(self.slopes[:n], out=self.sine_atan[:n])
        K.locate(lanes, cars, n, cs, cl, self.sine_atan)
        count = K.collision_candidates(cars, n, dt, self.pairs)
        while count < 0:
            self.pairs = np.zeros((2 * len(self.pairs), 2), dtype=np.int64)
            count = K.collision_candidates(cars, n, dt, self.pairs)
        if count:
            self._collide(count, dt)

    def predict(self, times: np.ndarray, rows: list[int] | None = None,
                speeds: list[float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``predict_trajectory_constant_speed(times)`` now of every vehicle, or of the vehicles
        ``rows`` as if at ``speeds`` (``kernels.predict``): positions x and y and headings, a row
        per vehicle."""
        n = self.n
        self._encode_routes()
        rows_ = np.arange(n) if rows is None else np.asarray(rows, dtype=np.int64)
        speeds_ = (np.ascontiguousarray(self.cars["speed"][:n]) if speeds is None
                   else np.asarray(speeds, dtype=float))
        px, py, ph, slopes = (np.zeros((len(rows_), len(times))) for _ in range(4))
        K.predict(self.lanes, self.cars, rows_, speeds_, self.cs, self.road_rows, self.routes,
                  self.route_lengths, times, px, py, ph, slopes)
        sine = ~np.isnan(slopes)
        if sine.any():  # SineLane.heading_at: heading + np.arctan(slope)
            ph[sine] = ph[sine] + np.arctan(slopes[sine])
        return px, py, ph

    def conflicts(self, horizon: float, step: float) -> Conflicts:
        """What ``is_conflict_possible(v1, v2, horizon, step)`` needs of every pair of vehicles now:
        their predicted trajectories and the times to test (``kernels.conflict_candidates``)."""
        n = self.n
        px, py, ph = self.predict(np.arange(step, horizon, step))
        out = np.zeros((max(n * n, 16), 4), dtype=np.int64)
        count = K.conflict_candidates(self.cars, n, px, py, ph, out)
        while count < 0:
            out = np.zeros((2 * len(out), 4), dtype=np.int64)
            count = K.conflict_candidates(self.cars, n, px, py, ph, out)
        candidates: dict[tuple[int, int], list[int]] = {}
        for i, j, t, sure in out[:count].tolist():
            candidates.setdefault((i, j), []).append(-1 if sure else t)
        return Conflicts({id(v): i for i, v in enumerate(self.vehicles)}, candidates, px, py, ph)

    def _encode_routes(self) -> None:
        """Each vehicle's route as (road, lane id or -1) rows for ``kernels.predict``."""
        roads = self.roads
        encoded = [[(roads[(f, t)], -1 if i is None else int(i)) for f, t, i in v.route or ()]
                   for v in self.vehicles]
        width = max(1, max(map(len, encoded), default=1))
        if self.routes.shape[1] < width:
            self.routes = np.zeros((self.n, width, 2), dtype=np.int64)
        for i, route in enumerate(encoded):
            self.route_lengths[i] = len(route)
            if route:
                self.routes[i, :len(route)] = route

    def _next_lanes(self, count: int) -> None:
        """``follow_road`` where the target lane ends: ``RoadNetwork.next_lane`` (which also pops
        the route's first road once driven)."""
        network, rng, cars = self.road.network, self.road.np_random, self.cars
        for i in self.ends[:count].tolist():
            v, car = self.vehicles[i], cars[i]
            position = np.array([car["x"], car["y"]])
            index = network.next_lane(self.lane_indices[car["next_target"]], route=v.route,
                                      position=position, np_random=rng)
            car["next_target"] = self.row[index]
            car["route_lane"], car["has_route"] = _route_lane(v.route), bool(v.route)

    def _collide(self, count: int, dt: float) -> None:
        """``handle_collisions`` for the candidate pairs in ``Road.step``'s order, on the rows
        (``kernels.collide``); the objects' crashes and hits written back to them (vehicles get
        theirs with the rest of their row, ``scatter``)."""
        everything, n = self.everything, self.n
        flags = np.array([(o.check_collisions, o.collidable, o.solid) for o in everything],
                         dtype=np.bool_)
        hit = np.zeros(len(everything), dtype=np.bool_)
        K.collide(self.cars, self.pairs, count, dt, flags, hit)
        for k in np.flatnonzero(hit).tolist():
            everything[k].hit = True
        for k, o in enumerate(everything[n:], start=n):
            if self.cars[k]["crashed"]:
                o.crashed = True
            if self.cars[k]["has_impact"]:
                o.impact = np.array([self.cars[k]["impact_x"], self.cars[k]["impact_y"]])


class Conflicts:
    """``RegulatedRoad.is_conflict_possible`` for the vehicles of one ``Traffic.conflicts`` call:
    highway-env's ``rotated_rectangles_intersect`` at the candidate times, in order (-1: a time at
    which it is certainly true)."""

    def __init__(self, rows: dict[int, int], candidates: dict[tuple[int, int], list[int]],
                 px: np.ndarray, py: np.ndarray, ph: np.ndarray):
        self.rows, self.candidates = rows, candidates
        self.px, self.py, self.ph = px, py, ph

    def possible(self, v1: Any, v2: Any) -> bool | None:
        i, j = self.rows[id(v1)], self.rows[id(v2)]
        px, py, ph = self.px, self.py, self.ph
        for t in self.candidates.get((i, j), ()):
            if t < 0 or utils.rotated_rectangles_intersect(
                    (np.array([px[i, t], py[i, t]]), 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, ph[i, t]),
                    (np.array([px[j, t], py[j, t]]), 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, ph[j, t])):
                return True
        return None
