"""The highway-env expert: IDM for acceleration and MOBIL for lanes, evaluated read-only.

The core is ``IDMVehicle.act`` / ``IDMVehicle.change_lane_policy`` with every side effect removed,
so it can label any state (DAgger, relabelling) without changing it: no ``follow_road()`` (it pops
the route), no lane-change timer, no target lane written. The vehicle's own IDM/MOBIL constants are
the expert's parameters (``CommandVehicle.configure``). It is stateless: what highway-env keeps in
timers and targets is read from the state instead (a change is in progress while the vehicle is
off-centre or its target lane differs).

Stock IDM + MOBIL collide regularly on highway-env's roads, so the expert adds defensive rules,
each documented where defined: no lane change into a lane someone else is changing into
(``_contested``), following a vehicle that is cutting in (``_cutting_in``), keeping with traffic
at a lane end (``_lane_end_acceleration``), gap acceptance where a priority road joins
(``yield_acceleration``) and before crossings (``crossing_acceleration``), and watching paths, not
lanes, inside crossings (``in_crossing_acceleration``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from roadmimic.envs.actions import Command
from roadmimic.envs.highway.vehicles import CommandVehicle

MIN_LANE_CHANGE_SPEED = 1.0  # [m/s] change_lane_policy: only change lane when moving


def mobil_lane(vehicle: CommandVehicle) -> LaneIndex | None:
    """The side lane MOBIL recommends from the current lane, if any (``IDMVehicle.mobil`` on each
    reachable side lane; when both qualify the last one wins, as in ``change_lane_policy``)."""
    network = vehicle.road.network
    front, _ = vehicle.road.neighbour_vehicles(vehicle, vehicle.lane_index)
    if abs(vehicle.speed) < MIN_LANE_CHANGE_SPEED and not isinstance(front, Obstacle):
        return None  # but a vehicle stopped at the end of its lane may still merge
    chosen = None
    for lane_index in network.side_lanes(vehicle.lane_index):
        if (network.get_lane(lane_index).is_reachable_from(vehicle.position)
                and not _contested(vehicle, lane_index) and vehicle.mobil(lane_index)):
            chosen = lane_index
    return chosen


def _contested(vehicle: CommandVehicle, lane_index: LaneIndex) -> bool:
    """Someone else is changing into ``lane_index`` within their desired gap of us, ahead or
    behind: ``change_lane_policy``'s abort test, applied before starting (MOBIL only looks at
    vehicles already in the lane)."""
    for other in vehicle.road.vehicles:  # the cheap tests first (ABC isinstance is slow)
        if (other is not vehicle and other.lane_index != lane_index
                and getattr(other, "target_lane_index", None) == lane_index
                and isinstance(other, ControlledVehicle)):
            d = vehicle.lane_distance_to(other)
            gap = vehicle.desired_gap(vehicle, other) if d > 0 else vehicle.desired_gap(other,
                                                                                      vehicle)
            if abs(d) < gap:
                return True
    return False


def changing_to(vehicle: CommandVehicle) -> LaneIndex | None:
    """The side lane a freely steered vehicle is changing to: it is more than ``LANE_CHANGE_COMMIT``
    off its lane centre and heading further that way (highway-env: lateral > 0 is right)."""
    lane = vehicle.lane
    s, lateral = vehicle.lane_coordinates(lane)
    angle = lane.local_angle(vehicle.heading, s)
    if abs(lateral) < LANE_CHANGE_COMMIT or lateral * angle <= 0:
        return None
    _from, _to, _id = vehicle.lane_index
    side = _id + int(np.sign(lateral))
    if not 0 <= side < len(vehicle.road.network.graph[_from][_to]):
        return None
    return _from, _to, side


LANE_CHANGE_COMMIT = 0.2  # [m]
LANE_CENTRED = 0.5  # [m]


def should_abort(vehicle: CommandVehicle) -> bool:
    """``change_lane_policy``'s abort test: someone else is changing into our target lane, close
    ahead within their desired gap."""
    target = vehicle.target_lane_index
    if vehicle.lane_index[:2] != target[:2]:
        return False
    for other in vehicle.road.vehicles:
        if (other is not vehicle and other.lane_index != target
                and getattr(other, "target_lane_index", None) == target
                and isinstance(other, ControlledVehicle)):
            d = vehicle.lane_distance_to(other)
            if 0 < d < vehicle.desired_gap(vehicle, other):
                return True
    return False


def _cutting_in(vehicle: CommandVehicle) -> ControlledVehicle | None:
    """The nearest vehicle ahead changing into our lane: it will be our leader before IDM's
    neighbour search (by closest lane) sees it there, so we follow it already."""
    lane_index = vehicle.lane_index
    best, best_d = None, np.inf
    for other in vehicle.road.vehicles:
        if (other is vehicle or getattr(other, "target_lane_index", None) != lane_index
                or other.lane_index == lane_index or not isinstance(other, ControlledVehicle)):
            continue
        d = vehicle.lane_distance_to(other)
        if 0 < d < best_d:
            best, best_d = other, d
    return best


def _merge_lane(vehicle: CommandVehicle) -> LaneIndex | None:
    network = vehicle.road.network
    return next((lane for lane in network.side_lanes(vehicle.lane_index)
                 if network.get_lane(lane).is_reachable_from(vehicle.position)), None)


def _lane_end_acceleration(vehicle: CommandVehicle, end: Obstacle, accel: float) -> float:
    """On a lane that ends (an obstacle ahead, as on MergeEnv's ramp): keep with the traffic of
    the lane to merge into and brake for the end only once a stop needs ``LANE_END_BRAKING`` of the
    comfortable deceleration; IDM's own gap to a standing obstacle would crawl from afar."""
    side = _merge_lane(vehicle)
    if side is None:
        return accel
    front, rear = vehicle.road.neighbour_vehicles(vehicle, side)
    flow = vehicle.acceleration(ego_vehicle=vehicle, front_vehicle=front, rear_vehicle=rear)
    room = (vehicle.lane_distance_to(end) - (vehicle.LENGTH + end.LENGTH) / 2
            - (vehicle.DISTANCE_WANTED - vehicle.LENGTH))
    needed = vehicle.speed ** 2 / (2 * max(room, 0.1))
    if needed > -LANE_END_BRAKING * vehicle.COMFORT_ACC_MIN or room <= 0:
        return min(flow, -needed)
    return flow


LANE_END_BRAKING = 0.8


def idm_acceleration(vehicle: CommandVehicle, target: LaneIndex) -> float:
    """``IDMVehicle.acceleration`` behind the current lane's leader, and while changing lanes the
    minimum with the target lane's leader (as ``IDMVehicle.act``)."""
    return _idm_acceleration(vehicle, target)[0]


def _idm_acceleration(vehicle: CommandVehicle, target: LaneIndex) -> tuple[float, str]:
    """``idm_acceleration`` and the rule that set it (see ``RULES``)."""
    road = vehicle.road
    front, rear = road.neighbour_vehicles(vehicle, vehicle.lane_index)
    accel = vehicle.acceleration(ego_vehicle=vehicle, front_vehicle=front, rear_vehicle=rear)
    rule = "idm_free" if front is None else "idm_follow"
    if isinstance(front, Obstacle):
        accel, rule = _lane_end_acceleration(vehicle, front, accel), "lane_end"
    cutting_in = _cutting_in(vehicle)
    if cutting_in is not None:
        behind = vehicle.acceleration(ego_vehicle=vehicle, front_vehicle=cutting_in)
        if behind < accel:
            accel, rule = behind, "cutting_in"
    if target != vehicle.lane_index:
        front, rear = road.neighbour_vehicles(vehicle, target)
        beside = vehicle.acceleration(ego_vehicle=vehicle, front_vehicle=front, rear_vehicle=rear)
        if beside < accel:
            accel, rule = beside, "target_lane_leader"
    return float(accel), rule


def _roads_into(graph: dict, node: str) -> list[tuple[str, str]]:
    return [(x, node) for x, tos in graph.items() if node in tos]


@dataclass(frozen=True)
class Junction:
    """A junction rule's view ahead: the distance to its node or line [m], and whether another
    vehicle makes the rule stop us."""

    distance: float
    conflict: bool


def yield_situation(vehicle: CommandVehicle) -> Junction | None:
    """Gap acceptance where a road of higher priority joins ours (a roundabout entry, a turn onto a
    priority road): a conflict if a priority vehicle reaches the junction node inside the window
    around our own arrival; ``None`` where no such road joins.

    Complements ``RegulatedRoad``, whose constant-speed conflict prediction misses a vehicle that
    pulls away from a stop. Looks at our lane and the next road of the route; priority vehicles on
    the roads into the node and on the roads before those. The first node with a conflict, else
    the first such node.
    """
    network, road = vehicle.road.network, vehicle.road
    graph = network.graph
    _from, _to, _ = vehicle.lane_index
    lane = vehicle.lane
    ahead = lane.length - vehicle.lane_coordinates(lane)[0]
    roads = [(_from, _to)]
    nxt = next((r[:2] for r in (vehicle.route or []) if r[0] == _to), None)
    if nxt is not None:
        roads.append(nxt)
    first = None
    for k, (a, b) in enumerate(roads):
        dist = ahead + (network.get_lane((a, b, 0)).length if k else 0.0)
        own = network.get_lane((a, b, 0)).priority
        feeders = [r for r in _roads_into(graph, b)
                   if r[0] != a and graph[r[0]][r[1]][0].priority > own]
        if not feeders:
            continue
        first = first or Junction(float(dist), False)
        before = {r: network.get_lane((*r, 0)).length for r in feeders}
        for r in feeders:
            for back in _roads_into(graph, r[0]):
                before.setdefault(back, network.get_lane((*back, 0)).length + before[r])
        a_max = vehicle.COMFORT_ACC_MAX
        v = max(vehicle.speed, 0.0)
        t_ego = (-v + np.sqrt(v * v + 2 * a_max * max(dist, 0.0))) / a_max
        for other in road.vehicles:
            key = other.lane_index[:2]
            if other is vehicle or key not in before:
                continue
            s = other.lane_coordinates(other.lane)[0]
            d_other = before[key] - s
            t_other = d_other / max(other.speed, 0.1)
            if d_other < YIELD_OCCUPIED or t_ego - YIELD_BEFORE < t_other < t_ego + YIELD_AFTER:
                return Junction(float(dist), True)
    return first


def yield_acceleration(vehicle: CommandVehicle) -> float | None:
    """The IDM acceleration toward a stopped virtual leader at the node ``yield_situation`` finds
    a conflict at; else ``None``."""
    situation = yield_situation(vehicle)
    if situation is None or not situation.conflict:
        return None
    return _idm_to_stop(vehicle, situation.distance)


YIELD_OCCUPIED = 8.0  # [m] a priority vehicle this close to the node is in the way already
YIELD_BEFORE = 2.0  # [s] a priority vehicle arriving this much earlier than us has cleared
YIELD_AFTER = 3.0  # [s] ...and one arriving this much later is far enough behind


def crossing_situation(vehicle: CommandVehicle) -> Junction | None:
    """Gap acceptance before an unsignalised crossing (a node with three or more roads out): on the
    approach, a conflict if ``RegulatedRoad.is_conflict_possible`` predicts one, for us pulling
    away at ``PROBE_SPEED_SHARE`` of our desired speed, with a vehicle inside the crossing or with
    one approaching it on a road of higher priority than our path through it. Once we could no
    longer stop comfortably before the line we commit: ``None`` then, as when not concerned.
    """
    road, graph = vehicle.road, vehicle.road.network.graph
    _from, _to, _ = vehicle.lane_index
    if len(graph.get(_to, {})) < 3:
        return None
    dist = vehicle.lane.length - vehicle.lane_coordinates(vehicle.lane)[0]
    if dist > CROSSING_LOOKAHEAD or vehicle.speed ** 2 / (2 * CROSSING_DECEL) > dist:
        return None
    path = next((r for r in (vehicle.route or []) if r[0] == _to), None)
    own = (road.network.get_lane((path[0], path[1], 0)) if path else vehicle.lane).priority
    # The road's own conflict test (PriorityRoad's horizon), RegulatedRoad's on a plain Road.
    conflict = getattr(road, "is_conflict_possible", RegulatedRoad.is_conflict_possible)
    probe = copy.copy(vehicle)  # a shallow copy: only its speed differs, nothing is written back
    probe.speed = max(vehicle.speed, PROBE_SPEED_SHARE * vehicle.desired_speed)
    for other in road.vehicles:
        if other is vehicle or not isinstance(other, ControlledVehicle):
            continue
        o_from, o_to, _ = other.lane_index
        inside = len(graph.get(o_from, {})) >= 3
        priority = len(graph.get(o_to, {})) >= 3 and other.lane.priority > own
        if (inside or priority) and conflict(probe, other):
            return Junction(float(dist), True)
    return Junction(float(dist), False)


def crossing_acceleration(vehicle: CommandVehicle) -> float | None:
    """Stop at the line of the crossing where ``crossing_situation`` finds a conflict; else
    ``None``."""
    situation = crossing_situation(vehicle)
    if situation is None or not situation.conflict:
        return None
    return _idm_to_stop(vehicle, situation.distance + vehicle.DISTANCE_WANTED - STOP_BACK)


CROSSING_LOOKAHEAD = 40.0  # [m] before the line
CROSSING_DECEL = 6.0  # [m/s^2] hardest braking we would still use to stop at the line
PROBE_SPEED_SHARE = 0.5
STOP_BACK = 3.0  # [m] stop with the centre this far before the line


def _idm_to_stop(vehicle: CommandVehicle, dist: float) -> float:
    """``IDMVehicle.acceleration`` behind a stationary leader ``dist`` ahead (centre to centre)."""
    v = max(vehicle.speed, 0.0)
    v0 = max(min(vehicle.target_speed, vehicle.lane.speed_limit or np.inf), 1e-2)
    free = vehicle.COMFORT_ACC_MAX * (1 - np.power(v / v0, vehicle.DELTA))
    ab = -vehicle.COMFORT_ACC_MAX * vehicle.COMFORT_ACC_MIN
    gap = vehicle.DISTANCE_WANTED + v * vehicle.TIME_WANTED + v * v / (2 * np.sqrt(ab))
    return float(free - vehicle.COMFORT_ACC_MAX * (gap / max(dist, 1e-2)) ** 2)


def path_leader(vehicle: CommandVehicle) -> tuple[Vehicle, float] | None:
    """Inside a crossing, the vehicle ahead whose predicted path meets ours
    (``RegulatedRoad.is_conflict_possible``) that we must follow hardest, with the
    ``IDMVehicle.acceleration`` behind it: one stopped across our path is in no lane of ours, so
    IDM's neighbour search would not see it."""
    road, graph = vehicle.road, vehicle.road.network.graph
    if len(graph.get(vehicle.lane_index[0], {})) < 3:
        return None
    conflict = getattr(road, "is_conflict_possible", RegulatedRoad.is_conflict_possible)
    found = None
    for other in road.vehicles:
        if (other is not vehicle and vehicle.front_distance_to(other) > 0
                and conflict(vehicle, other)):
            a = vehicle.acceleration(ego_vehicle=vehicle, front_vehicle=other)
            if found is None or a < found[1]:
                found = (other, a)
    return found


def in_crossing_acceleration(vehicle: CommandVehicle) -> float | None:
    """Follow ``path_leader``, if any."""
    found = path_leader(vehicle)
    return None if found is None else found[1]


def _with_yield(vehicle: CommandVehicle, accel: float, rule: str) -> tuple[float, str]:
    for stop, name in ((yield_acceleration(vehicle), "yield"),
                       (crossing_acceleration(vehicle), "crossing"),
                       (in_crossing_acceleration(vehicle), "in_crossing")):
        if stop is not None and stop < accel:
            accel, rule = stop, name
    return accel, rule


def held_steering(vehicle: CommandVehicle, target: LaneIndex) -> float:
    """The steering angle (highway-env's sign) to hold for one policy step toward ``target``'s
    centre: ``ControlledVehicle.steering_control`` with its gains no faster than the hold.

    ``steering_control`` is a per-frame controller: its heading loop (gain ``KP_HEADING`` = 5/s)
    multiplies the heading error by ``1 - KP_HEADING * hold`` per held command, which oscillates
    past a hold of 0.2 s and diverges past 0.4 s (the car weaves off the road). Here the heading
    gain is at most ``1 / hold`` (the heading error closes within one hold, no overshoot), the
    lateral gain at most ``1 / (LATERAL_HOLDS * hold)`` (the lane offset then shrinks by a real
    factor of 1/2 or less per hold, with the heading lagging one hold behind), and the lane
    heading aimed for is the one a hold ahead, so a constant-curvature arc follows a curved lane.
    For holds up to the stock time constants (0.1 s: ``TAU_PURSUIT``) it is ``steering_control``
    exactly, above ``STEER_MIN_SPEED``: below it the controller runs at that speed, so it turns
    more gently than it could. Both loops divide by the speed, so the steering per metre off the
    lane centre grows as 1/speed² (at 1 m/s a centimetre is full lock), and highway-env's floor
    (``not_zero``, 1e-2 m/s) turned a standing car's heading error of 1e-6 rad, rounding left by
    its last move, into full lock either way: a label no observation predicts, on a car that does
    not turn while it stands. At 5 m/s 3 cm off the centre asks for 0.05 rad.
    """
    hold = vehicle.hold
    lane = vehicle.road.network.get_lane(target)
    s, lateral = vehicle.lane_coordinates(lane)
    speed = max(vehicle.speed, STEER_MIN_SPEED)
    kp_lateral = min(vehicle.KP_LATERAL, 1.0 / (LATERAL_HOLDS * hold))
    kp_heading = min(vehicle.KP_HEADING, 1.0 / hold)
    future_heading = lane.heading_at(s + vehicle.speed * max(vehicle.TAU_PURSUIT, hold))
    heading_command = np.arcsin(np.clip(-kp_lateral * lateral / speed, -1, 1))
    heading_ref = future_heading + np.clip(heading_command, -np.pi / 4, np.pi / 4)
    heading_rate = kp_heading * utils.wrap_to_pi(heading_ref - vehicle.heading)
    slip = np.arcsin(np.clip(vehicle.LENGTH / 2 / speed * heading_rate, -1, 1))
    steering = np.arctan(2 * np.tan(slip))
    return float(np.clip(steering, -vehicle.MAX_STEERING_ANGLE, vehicle.MAX_STEERING_ANGLE))


LATERAL_HOLDS = 3.0
STEER_MIN_SPEED = 5.0  # [m/s] see held_steering


RULES = {
    "acceleration": ("idm_free", "idm_follow", "lane_end", "cutting_in", "target_lane_leader",
                     "yield", "crossing", "in_crossing", "crashed"),
    "lateral": ("keep", "mobil", "continue_change", "abort", "lane_keeping", "crashed"),
}
"""The rules ``expert_decision`` names: for the acceleration, the term that was the minimum
(IDM on a free road or behind the leader, ``_lane_end_acceleration``, ``_cutting_in``, the target
lane's leader during a change, ``yield_acceleration``, ``crossing_acceleration``,
``in_crossing_acceleration``); for the lateral command, MOBIL starting a change, a change in
progress kept or aborted (``should_abort``), or keeping the lane — ``lane_keeping`` is the
``accel_steer`` controller steering to a lane centre that MOBIL did not change."""


def expert_command(vehicle: CommandVehicle, accel_range: tuple[float, float]) -> Command:
    """The expert's command for ``vehicle`` now, in our frame (lateral +1 / steering > 0 = left)."""
    return expert_decision(vehicle, accel_range)[0]


def expert_decision(vehicle: CommandVehicle, accel_range: tuple[float, float]
                    ) -> tuple[Command, tuple[str, str]]:
    """``expert_command`` and the rules that made it, (acceleration rule, lateral rule) of
    ``RULES``: which expert rule a learner's miss comes from."""
    if vehicle.crashed:
        return (0.0, 0.0), ("crashed", "crashed")
    lane_index, target = vehicle.lane_index, vehicle.target_lane_index
    if vehicle.mode == "accel_lane":
        lateral, lateral_rule = 0.0, "keep"
        if lane_index != target:  # a lane change is in progress: keep it, unless it must abort
            lateral_rule = "continue_change"
            if should_abort(vehicle):
                lateral = float(np.sign(target[2] - lane_index[2]))  # back toward our lane
                target, lateral_rule = lane_index, "abort"
        elif abs(vehicle.lane_coordinates(vehicle.lane)[1]) <= LANE_CENTRED:
            # MOBIL only once centred: the stateless stand-in for change_lane_policy's timer,
            # which otherwise lets a vehicle turn back right after crossing the line
            chosen = mobil_lane(vehicle)
            if chosen is not None:
                lateral = float(np.sign(lane_index[2] - chosen[2]))  # ids grow to the right
                target, lateral_rule = chosen, "mobil"
        accel, rule = _with_yield(vehicle, *_idm_acceleration(vehicle, target))
        return (float(np.clip(accel, *accel_range)), lateral), (rule, lateral_rule)
    # accel_steer: steer toward the current lane or the one MOBIL picks (no memory, no timer);
    # a vehicle already moving off-centre toward a side lane is mid-change and keeps going.
    base = lane_index if lane_index[:2] == target[:2] else target
    chosen, lateral_rule = None, "lane_keeping"
    if base == lane_index:
        chosen = changing_to(vehicle)
        lateral_rule = "continue_change"
        if chosen is None:
            chosen, lateral_rule = mobil_lane(vehicle), "mobil"
    if chosen is None:
        lateral_rule = "lane_keeping"
    target = chosen if chosen is not None else base
    accel, rule = _with_yield(vehicle, *_idm_acceleration(vehicle, target))
    steering = -held_steering(vehicle, target)
    return (float(np.clip(accel, *accel_range)), float(steering)), (rule, lateral_rule)
