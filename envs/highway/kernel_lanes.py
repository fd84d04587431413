"""Lane geometry on the kernels (``highway_env.road.lane``, ``RoadNetwork``): lane coordinates,
headings, the closest lane, and constant-speed predictions along a route.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from roadmimic.envs.highway.kernel_arith import CIRCULAR, SINE, dot2, py_max, wrap_to_pi


@njit(cache=True)
def local_coordinates(lane, x, y, phi):
    """``lane.local_coordinates((x, y))``; ``phi``: ``np.arctan2`` of ``(x, y) - center`` (used by
    circular lanes only)."""
    if lane.kind == CIRCULAR:
        dx = x - lane.cx
        dy = y - lane.cy
        phase = lane.start_phase + wrap_to_pi(phi - lane.start_phase)
        r = math.sqrt(dot2(dx, dy, dx, dy))  # np.linalg.norm: sqrt(x.dot(x))
        return (lane.orientation * (phase - lane.start_phase) * lane.radius,
                lane.orientation * (lane.radius - r))
    dx = x - lane.sx
    dy = y - lane.sy
    s = dot2(dx, dy, lane.ux, lane.uy)
    r = dot2(dx, dy, lane.nx, lane.ny)
    if lane.kind == SINE:
        r = r - lane.amplitude * math.sin(lane.pulsation * s + lane.phase)
    return s, r


@njit(cache=True)
def sine_slope(lane, s):
    """The argument of ``np.arctan`` in ``SineLane.heading_at(s)``."""
    return lane.amplitude * lane.pulsation * math.cos(lane.pulsation * s + lane.phase)


@njit(cache=True)
def heading_at(lane, s, sine_atan):
    """``lane.heading_at(s)``; ``sine_atan``: ``np.arctan(sine_slope(lane, s))`` (sine lanes)."""
    if lane.kind == CIRCULAR:
        phi = lane.orientation * s / lane.radius + lane.start_phase
        return phi + np.pi / 2 * lane.orientation
    if lane.kind == SINE:
        return lane.heading + sine_atan
    return lane.heading


@njit(cache=True)
def on_lane(lane, s, r):
    """``lane.on_lane(position, s, r, margin=1)``."""
    return (abs(r) <= lane.width / 2 + 1
            and -lane.vehicle_length <= s < lane.length + lane.vehicle_length)


@njit(cache=True)
def coordinates(lanes, cars, phi, lo, hi, cs, cl, slopes):
    """``cs``/``cl`` of cars ``lo:hi`` on every lane; ``slopes``: ``sine_slope`` there, per sine
    lane (what ``distance_with_heading`` needs ``np.arctan`` of)."""
    for e in range(lo, hi):
        x, y = cars[e].x, cars[e].y
        for k in range(len(lanes)):
            lane = lanes[k]
            s, r = local_coordinates(lane, x, y, phi[e, lane.center] if lane.kind == CIRCULAR
                                     else 0.0)
            cs[e, k] = s
            cl[e, k] = r
            if lane.kind == SINE:
                slopes[e, lane.sine] = sine_slope(lane, s)


@njit(cache=True)
def locate(lanes, cars, n, cs, cl, sine_atan):
    """``get_closest_lane_index(position, heading)`` of vehicles ``0:n``: ``distance_with_heading``
    on every lane, then ``np.argmin`` (the first minimum, or the first NaN)."""
    for i in range(n):
        best = -1
        best_d = 0.0
        heading = cars[i].heading
        for k in range(len(lanes)):
            lane = lanes[k]
            s, r = cs[i, k], cl[i, k]
            lane_heading = heading_at(lane, s, sine_atan[i, lane.sine] if lane.kind == SINE
                                      else 0.0)
            angle = abs(wrap_to_pi(heading - lane_heading))
            d = abs(r) + py_max(s - lane.length, 0.0) + py_max(0.0 - s, 0.0) + 1.0 * angle
            if d != d:
                best = k
                break
            if best < 0 or d < best_d:
                best, best_d = k, d
        cars[i].lane = best


# --- predictions (ControlledVehicle.predict_trajectory_constant_speed) ---------------------------


@njit(cache=True)
def route_row(lanes, road_rows, routes, i, r, current_id):
    """``RouteNetwork.position_heading_along_route``'s ``head``: the lane of entry ``r`` of car
    ``i``'s route (``routes[i, r]``: road, lane id or -1 for none), a missing id taken from the
    current lane, clipped to the road's lanes."""
    road, lane_id = routes[i, r, 0], routes[i, r, 1]
    if lane_id < 0:
        lane_id = min(current_id, road_rows[road, 1] - 1)
    return road_rows[road, 0] + lane_id


@njit(cache=True)
def predict(lanes, cars, rows, speeds, cs, road_rows, routes, route_lengths, times, px, py, ph,
            slopes):
    """``ControlledVehicle.predict_trajectory_constant_speed(times)`` of the cars ``rows`` at
    ``speeds`` (``position_heading_along_route`` at ``s + speed * t``, lateral 0;
    ``route_lengths[i] = 0``: no route, the current lane), row ``o`` of the outputs for
    ``rows[o]``: positions ``px``, ``py``, headings ``ph`` but on sine lanes, where ``slopes``
    holds the argument of ``heading_at``'s ``np.arctan`` (and ``ph`` the lane's own heading);
    elsewhere ``slopes`` is NaN."""
    for o in range(len(rows)):
        i = rows[o]
        car = cars[i]
        s0 = cs[i, car.lane]
        current_id = lanes[car.lane].id
        for t in range(len(times)):
            longitudinal = s0 + speeds[o] * times[t]
            r = 0
            k = car.lane  # no route: [lane_index]
            if route_lengths[i]:
                k = route_row(lanes, road_rows, routes, i, r, current_id)
            while route_lengths[i] - r > 1 and longitudinal > lanes[k].length:
                longitudinal -= lanes[k].length
                r += 1
                k = route_row(lanes, road_rows, routes, i, r, current_id)
            lane = lanes[k]
            slopes[o, t] = np.nan
            if lane.kind == CIRCULAR:
                phi = lane.orientation * longitudinal / lane.radius + lane.start_phase
                px[o, t] = lane.cx + lane.radius * math.cos(phi)
                py[o, t] = lane.cy + lane.radius * math.sin(phi)
                ph[o, t] = heading_at(lane, longitudinal, 0.0)
                continue
            lateral = 0.0
            if lane.kind == SINE:
                lateral = 0.0 + lane.amplitude * math.sin(lane.pulsation * longitudinal
                                                          + lane.phase)
                slopes[o, t] = sine_slope(lane, longitudinal)
            px[o, t] = lane.sx + longitudinal * lane.ux + lateral * lane.nx
            py[o, t] = lane.sy + longitudinal * lane.uy + lateral * lane.ny
            ph[o, t] = lane.heading
