"""The drivers and their motion on the kernels: neighbours (``JoinedLanesRoad``), IDM and MOBIL
(``IDMVehicle``), the agents' commands and steering (``ControlledVehicle``, ``CommandVehicle``) and
the kinematics of ``Vehicle.step``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from roadmimic.envs.highway.kernel_arith import (
    AGENT_STEER,
    BACKGROUND,
    LANDMARK,
    OBSTACLE,
    SINE,
    clip,
    dot2,
    not_zero,
    py_max,
    py_min,
    wrap_to_pi,
)
from roadmimic.envs.highway.kernel_lanes import heading_at, on_lane, sine_slope


@njit(cache=True)
def _sign(n):
    return (n > 0) - (n < 0)


# --- neighbours and IDM (JoinedLanesRoad, RoadUser, IDMVehicle) --------------------------------


@njit(cache=True)
def neighbours(lanes, cars, cs, cl, link_ptr, link_lane, link_offset, e, k):
    """``JoinedLanesRoad.neighbour_vehicles(car e, lane k)``: (front, rear), -1 for none."""
    s = cs[e, k]
    front = rear = -1
    s_front = s_rear = 0.0
    for j in range(len(cars)):
        if j == e or cars[j].kind == LANDMARK:
            continue
        for li in range(link_ptr[k], link_ptr[k + 1]):
            lane_j = link_lane[li]
            s_v = cs[j, lane_j]
            if not on_lane(lanes[lane_j], s_v, cl[j, lane_j]):
                continue
            s_v = s_v + link_offset[li]
            if s <= s_v and (front < 0 or s_v <= s_front):
                s_front, front = s_v, j
            if s_v < s and (rear < 0 or s_v > s_rear):
                s_rear, rear = s_v, j
            break
    return front, rear


@njit(cache=True)
def lane_neighbours(lanes, cars, cs, cl, link_ptr, link_lane, link_offset, road_rows, e, out):
    """``features.lane_neighbours`` of car ``e`` into ``out`` (24 values): for its own lane, the
    one to the left and the one to the right, the leader then the follower
    (``neighbours``): present, gap (``lane_distance_to`` along that lane less half of each
    length), speed difference, and their speed across their own lane (``features._lateral_speed``).
    Returns False, ``out`` unfinished, where that speed would need a sine lane's heading (an
    ``np.arctan`` the kernels leave to numpy)."""
    own = lanes[cars[e].lane]
    first, count = road_rows[own.road, 0], road_rows[own.road, 1]
    for slot in range(3):
        lane_id = own.id + (0, -1, 1)[slot]  # own, left (ids grow to the right), right
        if not 0 <= lane_id < count:
            for c in range(8):
                out[8 * slot + c] = 0.0
            continue
        k = first + lane_id
        front, rear = neighbours(lanes, cars, cs, cl, link_ptr, link_lane, link_offset, e, k)
        for side in range(2):
            j = (front, rear)[side]
            at = 8 * slot + 4 * side
            if j < 0:
                for c in range(4):
                    out[at + c] = 0.0
                continue
            d = cs[j, k] - cs[e, k]
            other = cars[j]
            out[at] = 1.0
            out[at + 1] = (d if side == 0 else -d) - (cars[e].length + other.length) / 2
            out[at + 2] = other.speed - cars[e].speed
            lateral = 0.0
            if other.lane >= 0 and other.speed != 0.0:
                lane = lanes[other.lane]
                if lane.kind == SINE:
                    return False
                lateral = -other.speed * math.sin(
                    other.heading - heading_at(lane, cs[j, other.lane], 0.0))
            out[at + 3] = lateral
    return True


@njit(cache=True)
def lane_distance(lanes, cars, cs, e, f):
    """``RoadUser.lane_distance_to``: car ``f`` from car ``e`` along ``e``'s lane, or along the
    lane that follows or leads to it."""
    mine, theirs = cars[e].lane, cars[f].lane
    if theirs >= 0 and lanes[theirs].road != lanes[mine].road:
        s_self, s_other = cs[e, mine], cs[f, theirs]
        if lanes[theirs].origin == lanes[mine].destination:
            return lanes[mine].length - s_self + s_other
        if lanes[theirs].destination == lanes[mine].origin:
            return -(s_self + lanes[theirs].length - s_other)
    return cs[f, mine] - cs[e, mine]


@njit(cache=True)
def desired_gap(cars, i, e, f):
    """``IDMVehicle.desired_gap(ego e, front f)`` with car ``i``'s constants (projected)."""
    me, ego, front = cars[i], cars[e], cars[f]
    ab = -me.comfort_acc_max * me.comfort_acc_min
    ce, se = math.cos(ego.heading), math.sin(ego.heading)
    cf, sf = math.cos(front.heading), math.sin(front.heading)
    dv = dot2(ego.speed * ce - front.speed * cf, ego.speed * se - front.speed * sf, ce, se)
    return me.distance_wanted + ego.speed * me.time_wanted + ego.speed * dv / (2 * math.sqrt(ab))


@njit(cache=True)
def free_road_bases(lanes, cars, n, out):
    """The base of IDM's ``np.power(..., DELTA)`` for each vehicle as an ego:
    ``max(speed, 0) / abs(not_zero(target_speed))``, the target clipped by the lane's limit."""
    for e in range(n):
        ego = cars[e]
        target = ego.target_speed
        lane = lanes[ego.lane]
        if lane.has_limit:
            target = clip(target, 0.0, lane.speed_limit)
        out[e] = py_max(ego.speed, 0.0) / abs(not_zero(target))


@njit(cache=True)
def acceleration(lanes, cars, cs, powers, i, e, f):
    """``IDMVehicle.acceleration(ego e, front f)`` with car ``i``'s constants; ``powers[g, e]``:
    ``np.power(base of e, DELTA)`` for the DELTA of group g."""
    if e < 0 or cars[e].kind >= OBSTACLE:  # no ego, or not a Vehicle
        return 0.0
    me = cars[i]
    acc = me.comfort_acc_max * (1 - powers[me.delta_group, e])
    if f >= 0:
        d = lane_distance(lanes, cars, cs, e, f)
        ratio = desired_gap(cars, i, e, f) / not_zero(d)
        acc -= me.comfort_acc_max * (ratio * ratio)
    return acc


@njit(cache=True)
def reachable(lane, s, r):
    """``lane.is_reachable_from(position)`` at coordinates ``(s, r)``."""
    if lane.forbidden:
        return False
    return abs(r) <= 2 * lane.width and 0 <= s < lane.length + lane.vehicle_length


@njit(cache=True)
def mobil(lanes, cars, cs, cl, links, powers, i, k):
    """``IDMVehicle.mobil(lane k)`` for car ``i``."""
    link_ptr, link_lane, link_offset = links
    me = cars[i]
    new_preceding, new_following = neighbours(lanes, cars, cs, cl, link_ptr, link_lane,
                                              link_offset, i, k)
    new_following_a = acceleration(lanes, cars, cs, powers, i, new_following, new_preceding)
    new_following_pred_a = acceleration(lanes, cars, cs, powers, i, new_following, i)
    if new_following_pred_a < -me.max_braking_imposed:
        return False
    old_preceding, old_following = neighbours(lanes, cars, cs, cl, link_ptr, link_lane,
                                              link_offset, i, me.lane)
    self_pred_a = acceleration(lanes, cars, cs, powers, i, i, new_preceding)
    if me.route_lane >= 0:
        target_id = lanes[me.target].id
        if _sign(lanes[k].id - target_id) != _sign(me.route_lane - target_id):
            return False
        if self_pred_a < -me.max_braking_imposed:
            return False
    else:
        self_a = acceleration(lanes, cars, cs, powers, i, i, old_preceding)
        old_following_a = acceleration(lanes, cars, cs, powers, i, old_following, i)
        old_following_pred_a = acceleration(lanes, cars, cs, powers, i, old_following,
                                            old_preceding)
        jerk = self_pred_a - self_a + me.politeness * (
            new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
        if jerk < me.min_acc_gain:
            return False
    return True


@njit(cache=True)
def change_lane_policy(lanes, cars, cs, cl, links, powers, n, i):
    """``IDMVehicle.change_lane_policy`` for car ``i``: abort a change someone else is making into
    the same lane, or, every ``LANE_CHANGE_DELAY``, MOBIL on the reachable side lanes."""
    me = cars[i]
    if me.lane != me.target:
        if lanes[me.lane].road == lanes[me.target].road:
            for v in range(n):
                other = cars[v]
                if v != i and other.lane != me.target and other.target == me.target:
                    d = lane_distance(lanes, cars, cs, i, v)
                    d_star = desired_gap(cars, i, i, v)
                    if 0 < d < d_star:
                        me.target = me.lane
                        break
        return
    if not me.lane_change_delay < me.timer:
        return
    me.timer = 0.0
    lane = lanes[me.lane]
    for k in (lane.left, lane.right):
        if k < 0 or not reachable(lanes[k], cs[i, k], cl[i, k]):
            continue
        if abs(me.speed) < 1:
            continue
        if mobil(lanes, cars, cs, cl, links, powers, i, k):
            me.target = k


@njit(cache=True)
def follow(lanes, cars, n, cs, ends):
    """The target lane before ``follow_road`` (``CommandVehicle.act`` in ``accel_steer`` mode first
    tracks the lane driven) as ``next_target``, and in ``ends`` the vehicles whose target lane
    ends there (``after_end``), for ``RoadNetwork.next_lane`` to replace it. Returns how many.
    Without a route at a dead end, ``next_lane`` returns the lane itself and changes nothing: not
    in ``ends``."""
    count = 0
    for i in range(n):
        car = cars[i]
        if car.crashed:
            continue
        target = car.target
        if car.kind == AGENT_STEER and lanes[car.lane].road == lanes[target].road:
            target = car.lane
        car.next_target = target
        lane = lanes[target]
        if cs[i, target] > lane.length - lane.vehicle_length / 2 and (
                car.has_route or not lane.dead_end):
            ends[count] = i
            count += 1
    return count


@njit(cache=True)
def act(lanes, cars, n, cs, cl, links, powers, sine_slopes, asin_args, steers):
    """``road.act()`` up to the steering angles: every vehicle in order takes its
    ``next_target``, then background vehicles run ``change_lane_policy`` and IDM
    (``IDMVehicle.act``) and agents take their command (``CommandVehicle.act``).

    Vehicles that steer with ``steering_control`` get ``steers[i] = True``, the argument of its
    first ``np.arcsin`` in ``asin_args[i]`` and, on a sine target lane, that of the ``np.arctan``
    in its ``heading_at`` in ``sine_slopes[i]``; the rest of ``steering_control`` is
    ``steer_heading``."""
    link_ptr, link_lane, link_offset = links
    for i in range(n):
        car = cars[i]
        steers[i] = False
        asin_args[i] = 0.0
        sine_slopes[i] = 0.0
        if car.crashed:
            continue
        car.target = car.next_target
        if car.kind == BACKGROUND:
            if car.lane_change:
                change_lane_policy(lanes, cars, cs, cl, links, powers, n, i)
            front, _ = neighbours(lanes, cars, cs, cl, link_ptr, link_lane, link_offset, i,
                                  car.lane)
            acc = acceleration(lanes, cars, cs, powers, i, i, front)
            if car.lane != car.target:
                front, _ = neighbours(lanes, cars, cs, cl, link_ptr, link_lane, link_offset, i,
                                      car.target)
                acc = py_min(acc, acceleration(lanes, cars, cs, powers, i, i, front))
            car.acceleration = clip(acc, -car.acc_max, car.acc_max)
        else:
            car.acceleration = py_max(car.command_acc, -car.speed / car.sim_step)
        if car.kind == AGENT_STEER:
            car.steering = clip(-car.command_lat, -car.max_steering, car.max_steering)
            continue
        # ControlledVehicle.steering_control, first part
        lane = lanes[car.target]
        s, r = cs[i, car.target], cl[i, car.target]
        if lane.kind == SINE:
            sine_slopes[i] = sine_slope(lane, s + car.speed * car.tau_pursuit)
        lateral_speed_command = -car.kp_lateral * r
        asin_args[i] = clip(lateral_speed_command / not_zero(car.speed), -1.0, 1.0)
        steers[i] = True


@njit(cache=True)
def steer_heading(lanes, cars, n, cs, steers, sine_atan, heading_commands, out):
    """``steering_control`` from ``heading_command = np.arcsin(...)`` to the argument of the
    ``np.arcsin`` of the slip angle (``out``)."""
    for i in range(n):
        out[i] = 0.0
        if not steers[i]:
            continue
        car = cars[i]
        lane = lanes[car.target]
        future_heading = heading_at(lane, cs[i, car.target] + car.speed * car.tau_pursuit,
                                    sine_atan[i])
        heading_ref = future_heading + clip(heading_commands[i], -np.pi / 4, np.pi / 4)
        heading_rate_command = car.kp_heading * wrap_to_pi(heading_ref - car.heading)
        out[i] = clip(car.length / 2 / not_zero(car.speed) * heading_rate_command, -1.0, 1.0)


@njit(cache=True)
def steer_finish(cars, n, steers, angles, steerings):
    """The end of ``steering_control`` (``angles``: ``np.arctan(2 * np.tan(slip))``) and of
    ``act`` (the steering clipped again), then ``Vehicle.clip_actions``; the steering angles are
    copied to ``steerings`` for ``np.tan``."""
    for i in range(n):
        car = cars[i]
        if steers[i]:
            angle = clip(angles[i], -car.max_steering, car.max_steering)
            car.steering = clip(angle, -car.max_steering, car.max_steering)
        if car.crashed:
            car.steering = 0.0
            car.acceleration = -1.0 * car.speed
        if car.speed > car.max_speed:
            car.acceleration = py_min(car.acceleration, 1.0 * (car.max_speed - car.speed))
        elif car.speed < car.min_speed:
            car.acceleration = py_max(car.acceleration, 1.0 * (car.min_speed - car.speed))
        steerings[i] = car.steering


@njit(cache=True)
def move(cars, n, dt, betas, centers, dx, dy):
    """``IDMVehicle.step`` (timer), ``Vehicle.step`` with ``betas = np.arctan(1 / 2 *
    np.tan(steering))`` (the closest-lane search is ``locate``), then ``RoadUser.step``'s floor at
    speed 0. ``dx``, ``dy``: the new position less each circle centre, for ``np.arctan2``."""
    for i in range(n):
        car = cars[i]
        car.timer += dt
        beta = betas[i]
        vx = car.speed * math.cos(car.heading + beta)
        vy = car.speed * math.sin(car.heading + beta)
        car.x += vx * dt
        car.y += vy * dt
        if car.has_impact:
            car.x += car.impact_x
            car.y += car.impact_y
            car.crashed = True
            car.has_impact = False
        car.heading += car.speed * math.sin(beta) / (car.length / 2) * dt
        car.speed += car.acceleration * dt
        if car.speed < 0.0:
            car.speed = 0.0
        for c in range(len(centers)):
            dx[i, c] = car.x - centers[c, 0]
            dy[i, c] = car.y - centers[c, 1]
