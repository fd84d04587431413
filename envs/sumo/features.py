"""The opt-in observation blocks on SUMO (``envs.observation.OPTION_LAYOUT``), from the queries the
expert makes (``envs.sumo.expert``): ``getLeader`` / ``getFollower`` and ``getNeighbors`` for the
own and side lanes, ``getBestLanes`` for a lane that leaves the route, ``getRoute`` and the lane
shapes for the turns ahead, ``getNextTLS`` for the next light. Gaps are as SUMO reports them (net of
the follower's minGap) plus the expert's minGap, so the own leader's matches the record's ``gap``.
With SUMO's default lane-change model a change is instantaneous, so lateral speeds
(``getLateralSpeed``) are zero unless a scenario uses the sublane model.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import libsumo

from roadmimic.envs.sumo.expert import LEFT, RIGHT

if TYPE_CHECKING:
    from roadmimic.envs.sumo.backend import SumoBackend

_ABSENT = (0.0, 0.0, 0.0, 0.0)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _slot(b: SumoBackend, vid: str, found: tuple[str, float] | None) -> tuple[float, ...]:
    if not found or not found[0]:
        return _ABSENT
    other, dist = found
    speed = b._results.get(other, {}).get(libsumo.VAR_SPEED)
    if speed is None:
        speed = libsumo.vehicle.getSpeed(other)
    return (1.0, float(dist) + b.min_gap, float(speed) - float(b._records[vid]["speed"]),
            float(libsumo.vehicle.getLateralSpeed(other)))


def _side(vid: str, side: int, leaders: bool) -> tuple[str, float] | None:
    mode = (1 if side == RIGHT else 0) | (2 if leaders else 0)  # getNeighbors bit layout
    found = libsumo.vehicle.getNeighbors(vid, mode)
    return min(found, key=lambda n: n[1]) if found else None


def lane_neighbours(b: SumoBackend, vid: str) -> tuple[float, ...]:
    """Leader and follower in the own lane, the lane to the left and the one to the right."""
    rec = b._records[vid]
    leader = (rec["leader_id"], rec["gap"] - b.min_gap) if rec["leader_id"] else None
    values = list(_slot(b, vid, leader) + _slot(b, vid, libsumo.vehicle.getFollower(
        vid, b.lookahead)))
    for side in (LEFT, RIGHT):
        values += _slot(b, vid, _side(vid, side, True)) + _slot(b, vid, _side(vid, side, False))
    return tuple(values)


def lane_end(b: SumoBackend, vid: str) -> tuple[float, float, float]:
    """Whether the own lane stops short of the route (``getBestLanes``' offset), how far its end
    is and the side to leave it by — the expert's strategic lane change and stop."""
    lane_id = b._lane_info[vid][0]
    if lane_id.startswith(":"):
        return 0.0, 0.0, 0.0
    best = libsumo.vehicle.getBestLanes(vid)
    longest = max(entry[1] for entry in best)
    for lane, length, _, offset, *_ in best:
        if lane == lane_id and offset != 0 and length < longest:
            remaining = length - libsumo.vehicle.getLanePosition(vid)
            return 1.0, float(remaining), float(math.copysign(1.0, offset))
    return 0.0, 0.0, 0.0


def _end_heading(lane_id: str) -> float:
    shape = libsumo.lane.getShape(lane_id)
    (x0, y0), (x1, y1) = shape[-2], shape[-1]
    return math.atan2(y1 - y0, x1 - x0)


def route(b: SumoBackend, vid: str) -> tuple[float, float, float, float, float]:
    """Heading change to the end of the route's next edge and of its last edge, and the length
    left on the current lane."""
    lane_id, here, _ = b._lane_info[vid]
    edges = libsumo.vehicle.getRoute(vid)
    index = libsumo.vehicle.getRouteIndex(vid)

    def turn(edge: str | None) -> tuple[float, float]:
        if edge is None:
            return 0.0, 1.0
        delta = _wrap(_end_heading(f"{edge}_0") - here)
        return math.sin(delta), math.cos(delta)

    nxt = edges[index + 1] if 0 <= index < len(edges) - 1 else None
    final = edges[-1] if edges and index < len(edges) - 1 else None
    remaining = libsumo.lane.getLength(lane_id) - libsumo.vehicle.getLanePosition(vid)
    return (*turn(nxt), *turn(final), float(max(remaining, 0.0)))


def signals(b: SumoBackend, vid: str) -> tuple[float, float, float]:
    """The next traffic light ahead (``getNextTLS``): red, yellow, its distance."""
    tls = libsumo.vehicle.getNextTLS(vid)
    if not tls:
        return 0.0, 0.0, 0.0
    _, _, dist, state = tls[0]
    return float(bool(state) and state in "rRu"), float(bool(state) and state in "yY"), float(dist)


BLOCKS = {"lane_neighbours": lane_neighbours, "lane_end": lane_end, "route": route,
          "signals": signals}


def extras(b: SumoBackend, options: list[str]) -> dict[str, dict[str, tuple[float, ...]]]:
    """``Snapshot.extras`` for the live controlled vehicles."""
    return {vid: {o: BLOCKS[o](b, vid) for o in options} for vid in b._controlled}
