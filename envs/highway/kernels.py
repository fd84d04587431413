"""Compiled kernels of the fast highway-env engine: one frame of ``road.act(); road.step(dt)`` on
the road's state as arrays (``envs.highway.traffic`` holds the arrays and runs the stages).

Each kernel is the arithmetic of the highway-env function it names, line by line, with the same
floating-point operations in the same order. Numba compiles without ``fastmath``, so ``+ - * /``
and ``sqrt`` are IEEE-exact and nothing is contracted or reassociated; ``math.cos``/``math.sin``
call the C library, as numpy's float64 ``cos``/``sin`` do; ``np.dot`` of two 2-vectors and ``@`` are
numpy's BLAS kernels, whose rounding depends on the kernel OpenBLAS picks for the CPU: on the one
``core.numerics`` pins, ``ddot`` is unfused (``dot2``) and ``dgemm`` fused (``gemm2``). Which of
these hold on the running machine is checked once (``traffic.calibrated``) before the kernels are
used.

What is *not* computed here: numpy's ``arctan``, ``arcsin``, ``tan``, ``arctan2`` and ``power``,
which on CPUs with AVX-512 come from numpy's own vectorised implementations and differ from the C
library in the last bit. The kernels are split where those are needed; ``traffic`` calls the numpy
function on all vehicles at once between two kernels, which gives each element the doubles of the
scalar call highway-env makes. ``np.power(x, 2)`` with a scalar exponent is ``x * x`` in numpy,
so IDM's interaction term is squared here.

Arrays: ``lanes`` (``LANE``, in ``get_closest_lane_index``'s order), ``cars`` (``CAR``: the road's
vehicles, then its objects, as ``vehicles + objects``); ``cs``/``cl`` the longitudinal and lateral
coordinates of every car on every lane; ``links`` (CSR ``link_ptr``, ``link_lane``,
``link_offset``) the lanes ``JoinedLanesRoad.neighbour_vehicles`` searches for each lane.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import types
from numba.extending import intrinsic

STRAIGHT, SINE, CIRCULAR = 0, 1, 2  # lane kinds
BACKGROUND, AGENT_LANE, AGENT_STEER, OBSTACLE, LANDMARK = 0, 1, 2, 3, 4  # car kinds

_f, _i, _b = np.float64, np.int64, np.bool_
LANE = np.dtype([
    ("kind", _i), ("center", _i), ("sine", _i),  # index among the circle centres / sine lanes
    ("road", _i), ("origin", _i), ("destination", _i), ("id", _i),  # graph nodes and road
    ("left", _i), ("right", _i),  # RoadNetwork.side_lanes (-1: none)
    ("forbidden", _b), ("has_limit", _b), ("dead_end", _b),  # dead end: no road leaves the end
    ("sx", _f), ("sy", _f), ("ux", _f), ("uy", _f), ("nx", _f), ("ny", _f),  # start, directions
    ("cx", _f), ("cy", _f), ("radius", _f), ("start_phase", _f), ("orientation", _f),  # circles
    ("amplitude", _f), ("pulsation", _f), ("phase", _f),  # sine lanes
    ("length", _f), ("width", _f), ("heading", _f), ("speed_limit", _f), ("vehicle_length", _f),
], align=True)
CAR = np.dtype([
    ("kind", _i), ("lane", _i), ("target", _i), ("next_target", _i), ("route_lane", _i),
    ("delta_group", _i), ("crashed", _b), ("has_impact", _b), ("lane_change", _b),
    ("has_route", _b),
    ("x", _f), ("y", _f), ("heading", _f), ("speed", _f), ("timer", _f),
    ("steering", _f), ("acceleration", _f), ("impact_x", _f), ("impact_y", _f),
    ("target_speed", _f), ("command_acc", _f), ("command_lat", _f), ("sim_step", _f),
    # IDMVehicle / ControlledVehicle / Vehicle constants (per vehicle: apply_driver shadows them)
    ("comfort_acc_max", _f), ("comfort_acc_min", _f), ("distance_wanted", _f),
    ("time_wanted", _f), ("delta", _f), ("politeness", _f), ("min_acc_gain", _f),
    ("max_braking_imposed", _f), ("acc_max", _f), ("max_steering", _f), ("kp_lateral", _f),
    ("kp_heading", _f), ("tau_pursuit", _f), ("lane_change_delay", _f), ("max_speed", _f),
    ("min_speed", _f), ("length", _f), ("width", _f), ("diagonal", _f),
], align=True)


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma``, the CPU's fused multiply-add)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True)
def dot2(a0, a1, b0, b1):
    """``np.dot`` of ``(a0, a1)`` and ``(b0, b1)``: numpy adds 0 to BLAS ``ddot``, whose loop on
    the pinned OpenBLAS kernel (``core.numerics``) is ``dot += a[i] * b[i]`` from 0, unfused."""
    return ((0.0 + a0 * b0) + a1 * b1) + 0.0


@njit(cache=True)
def gemm2(a0, a1, b0, b1):
    """An element of a 2 x 2 by 2 x 4 ``@`` (BLAS ``dgemm``), which on the pinned kernel adds
    each product by a fused multiply-add, from 0, and numpy adds 0."""
    return _fma(a1, b1, a0 * b0 + 0.0) + 0.0


@njit(cache=True)
def wrap_to_pi(x):
    """``utils.wrap_to_pi`` (numba's float ``%`` is Python's, as numpy's ``remainder``)."""
    return ((x + np.pi) % (2 * np.pi)) - np.pi


@njit(cache=True)
def not_zero(x):
    """``utils.not_zero`` with its default ``eps = 1e-2``."""
    if abs(x) > 1e-2:
        return x
    if x >= 0:
        return 1e-2
    return -1e-2


@njit(cache=True)
def clip(x, lo, hi):
    """``np.clip`` of one number (``lo <= hi``)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(cache=True)
def py_min(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@njit(cache=True)
def py_max(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a``."""
    return b if b > a else a


@njit(cache=True)
def cos_sin(x):
    """``math.cos`` and ``math.sin`` of each element, as the kernels call them."""
    c, s = np.empty_like(x), np.empty_like(x)
    for i in range(len(x)):
        c[i], s[i] = math.cos(x[i]), math.sin(x[i])
    return c, s


@njit(cache=True)
def _sign(n):
    return (n > 0) - (n < 0)


# --- lane geometry (highway_env.road.lane) -----------------------------------------------------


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


# --- collisions (Road.step) --------------------------------------------------------------------

MARGIN = 1e-6  # [m] as envs.highway.fast: what the filters give away to rounding


@njit(cache=True)
def _apart(cars, dt, a, b):
    """``fast._apart`` on cars ``a`` and ``b``: a separating axis proves that
    ``utils.are_polygons_intersecting`` finds neither intersecting nor about to intersect."""
    ca, sa = math.cos(cars[a].heading), math.sin(cars[a].heading)
    cb, sb = math.cos(cars[b].heading), math.sin(cars[b].heading)
    la, wa = cars[a].length / 2, cars[a].width / 2
    lb, wb = cars[b].length / 2, cars[b].width / 2
    dx, dy = cars[a].x - cars[b].x, cars[a].y - cars[b].y
    vx = cars[a].speed * ca * dt - cars[b].speed * cb * dt
    vy = cars[a].speed * sa * dt - cars[b].speed * sb * dt
    return _gap_on_an_axis(dx, dy, vx, vy, ca, sa, la, wa, cb, sb, lb, wb)


@njit(cache=True)
def _gap_on_an_axis(dx, dy, vx, vy, ca, sa, la, wa, cb, sb, lb, wb):
    """Two rectangles (centre offset ``dx, dy``; half-lengths, half-widths, heading cosines and
    sines) apart by more than ``MARGIN`` on one of their four edge normals, after the relative
    displacement ``vx, vy`` is taken off the gap (zero: the rectangles as they stand)."""
    for axis in range(4):
        if axis == 0:
            nx, ny = ca, sa
        elif axis == 1:
            nx, ny = -sa, ca
        elif axis == 2:
            nx, ny = cb, sb
        else:
            nx, ny = -sb, cb
        reach_a = la * abs(ca * nx + sa * ny) + wa * abs(ca * ny - sa * nx)
        reach_b = lb * abs(cb * nx + sb * ny) + wb * abs(cb * ny - sb * nx)
        gap = abs(dx * nx + dy * ny) - reach_a - reach_b - abs(vx * nx + vy * ny)
        if gap > MARGIN:
            return True
    return False


@njit(cache=True)
def collision_candidates(cars, n, dt, out):
    """The pairs ``(i, j)``, in ``Road.step``'s order (vehicle ``i``, then the vehicles after it
    and the objects), for which ``handle_collisions`` may change something: not rejected by
    ``_is_colliding``'s distance pre-check (with ``MARGIN``) nor proven apart. Returns how many
    were written to ``out`` (grown by the caller when full: -1)."""
    count = 0
    for i in range(n):
        for j in range(i + 1, len(cars)):
            dx, dy = cars[j].x - cars[i].x, cars[j].y - cars[i].y
            reach = (cars[i].diagonal + cars[j].diagonal) / 2 + cars[i].speed * dt + MARGIN
            if dx * dx + dy * dy > reach * reach or _apart(cars, dt, i, j):
                continue
            if count == len(out):
                return -1
            out[count, 0], out[count, 1] = i, j
            count += 1
    return count


@njit(cache=True)
def _polygon(car, out):
    """``RoadObject.polygon``: the rectangle's corners rotated (``rotation @ points``, numpy's
    GEMM, ``gemm2``) and shifted, the first repeated."""
    c, s = math.cos(car.heading), math.sin(car.heading)
    hl, hw = car.length / 2, car.width / 2
    corners = ((-hl, -hw), (-hl, hw), (hl, hw), (hl, -hw))
    for k in range(4):
        px, py = corners[k]
        out[k, 0] = gemm2(c, -s, px, py) + car.x
        out[k, 1] = gemm2(s, c, px, py) + car.y
    out[4, 0], out[4, 1] = out[0, 0], out[0, 1]


@njit(cache=True)
def _project(polygon, nx, ny):
    """``utils.project_polygon``: min and max of the points' projections on the axis."""
    lo = hi = dot2(polygon[0, 0], polygon[0, 1], nx, ny)
    for k in range(1, 5):
        p = dot2(polygon[k, 0], polygon[k, 1], nx, ny)
        if p < lo:
            lo = p
        if p > hi:
            hi = p
    return lo, hi


@njit(cache=True)
def _interval_distance(min_a, max_a, min_b, max_b):
    return min_b - max_a if min_a < min_b else min_a - max_b


@njit(cache=True)
def _intersecting(a, b, dax, day, dbx, dby):
    """``utils.are_polygons_intersecting`` (the separating-axis test): intersecting, will
    intersect, translation (valid when it will)."""
    intersecting = will_intersect = True
    min_distance = np.inf
    ax = ay = 0.0
    for polygon in (a, b):
        for k in range(4):
            nx = -polygon[k + 1, 1] + polygon[k, 1]
            ny = polygon[k + 1, 0] - polygon[k, 0]
            norm = math.sqrt(dot2(nx, ny, nx, ny))
            nx, ny = nx / norm, ny / norm
            min_a, max_a = _project(a, nx, ny)
            min_b, max_b = _project(b, nx, ny)
            if _interval_distance(min_a, max_a, min_b, max_b) > 0:
                intersecting = False
            projection = dot2(nx, ny, dax - dbx, day - dby)
            if projection < 0:
                min_a += projection
            else:
                max_a += projection
            distance = _interval_distance(min_a, max_a, min_b, max_b)
            if distance > 0:
                will_intersect = False
            if not intersecting and not will_intersect:
                break  # the edges of this polygon; the other's are still tested
            if abs(distance) < min_distance:
                min_distance = abs(distance)
                cx = (((a[0, 0] + a[1, 0]) + a[2, 0]) + a[3, 0]) / 4 \
                    - (((b[0, 0] + b[1, 0]) + b[2, 0]) + b[3, 0]) / 4
                cy = (((a[0, 1] + a[1, 1]) + a[2, 1]) + a[3, 1]) / 4 \
                    - (((b[0, 1] + b[1, 1]) + b[2, 1]) + b[3, 1]) / 4
                if dot2(cx, cy, nx, ny) > 0:
                    ax, ay = nx, ny
                else:
                    ax, ay = -nx, -ny
    return intersecting, will_intersect, min_distance * ax, min_distance * ay


@njit(cache=True)
def collide(cars, pairs, count, dt, flags, hit):
    """``handle_collisions(other, dt)`` for each candidate pair ``(i, j)`` in order: crashes and
    impacts into ``cars``, ``hit`` for objects that are not solid. ``flags[k]``: the object's
    ``check_collisions``, ``collidable``, ``solid``; ``cars.kind == OBSTACLE`` is ``Obstacle``."""
    a, b = np.empty((5, 2)), np.empty((5, 2))
    for q in range(count):
        i, j = pairs[q, 0], pairs[q, 1]
        me, other = cars[i], cars[j]
        if not (flags[i, 0] or flags[j, 0]) or not (flags[i, 1] and flags[j, 1]):
            continue
        dx, dy = other.x - me.x, other.y - me.y
        if math.sqrt(dot2(dx, dy, dx, dy)) > (me.diagonal + other.diagonal) / 2 + me.speed * dt:
            continue  # _is_colliding's spherical pre-check
        _polygon(me, a)
        _polygon(other, b)
        dax, day = me.speed * math.cos(me.heading) * dt, me.speed * math.sin(me.heading) * dt
        dbx = other.speed * math.cos(other.heading) * dt
        dby = other.speed * math.sin(other.heading) * dt
        intersecting, will, tx, ty = _intersecting(a, b, dax, day, dbx, dby)
        solid = flags[i, 2] and flags[j, 2]
        if will and solid:
            if other.kind == OBSTACLE:
                me.has_impact, me.impact_x, me.impact_y = True, tx, ty
            elif me.kind == OBSTACLE:
                other.has_impact, other.impact_x, other.impact_y = True, tx, ty
            else:
                me.has_impact, me.impact_x, me.impact_y = True, tx / 2, ty / 2
                other.has_impact, other.impact_x, other.impact_y = True, -tx / 2, -ty / 2
        if intersecting:
            if solid:
                me.crashed = other.crashed = True
            if not flags[i, 2]:
                hit[i] = True
            if not flags[j, 2]:
                hit[j] = True


# --- priority rules (RegulatedRoad.enforce_road_rules) ------------------------------------------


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


@njit(cache=True)
def _separated(xa, ya, ha, la, wa, xb, yb, hb, lb, wb):
    """Rectangles (centre, length, width, heading) apart by more than ``MARGIN`` on one of their
    edge normals: no point of one is in the other."""
    ca, sa, cb, sb = math.cos(ha), math.sin(ha), math.cos(hb), math.sin(hb)
    return _gap_on_an_axis(xa - xb, ya - yb, 0.0, 0.0, ca, sa, la / 2, wa / 2, cb, sb, lb / 2,
                           wb / 2)


@njit(cache=True)
def _centre_inside(xa, ya, xb, yb, hb, lb, wb):
    """``point_in_rotated_rectangle(centre a, centre b, lb, wb, hb)`` (its offset turned by
    ``R(+hb)``, as highway-env does) true by more than ``MARGIN``: a's centre is one of the points
    ``has_corner_inside`` tests, so it is certainly true."""
    c, s = math.cos(hb), math.sin(hb)
    dx, dy = xa - xb, ya - yb
    return (abs(c * dx - s * dy) < lb / 2 - MARGIN) and (abs(s * dx + c * dy) < wb / 2 - MARGIN)


@njit(cache=True)
def pair_candidates(x1, y1, h1, x2, y2, h2, length_1, la, wa, lb, wb, out):
    """``conflict_candidates`` for one pair on predictions given as arrays (the expert's and the
    observation's conflict tests between the regulation's), with every test conservative, so that
    it holds on a machine whose numpy the kernels do not reproduce: the times, in order, at which
    ``is_conflict_possible`` may run ``rotated_rectangles_intersect`` (the distance pre-check
    within ``MARGIN`` of ``length_1``, the rectangles not ``_separated``), written to ``out``;
    ``-1`` for a time at which it certainly runs and is true (the distance under ``length_1``
    by ``MARGIN``, a centre inside), after which none. Returns how many."""
    count = 0
    for t in range(min(len(x1), len(x2))):
        dx, dy = x2[t] - x1[t], y2[t] - y1[t]
        distance = math.sqrt(dx * dx + dy * dy)
        if distance > length_1 + MARGIN:
            continue
        if (_separated(x1[t], y1[t], h1[t], la, wa, x2[t], y2[t], -h2[t], lb, wb)
                and _separated(x2[t], y2[t], h2[t], lb, wb, x1[t], y1[t], -h1[t], la, wa)):
            continue
        if distance < length_1 - MARGIN and (
                _centre_inside(x1[t], y1[t], x2[t], y2[t], h2[t], lb, wb)
                or _centre_inside(x2[t], y2[t], x1[t], y1[t], h1[t], la, wa)):
            out[count] = -1
            return count + 1
        out[count] = t
        count += 1
    return count


@njit(cache=True)
def conflict_candidates(cars, n, px, py, ph, out):
    """For each pair ``i < j`` in ``enforce_road_rules``' order, the prediction times at which
    ``is_conflict_possible`` would run ``rotated_rectangles_intersect``
    (``np.linalg.norm(p2 - p1) <= v1.LENGTH``), less those where it must be false, neither
    rectangle's points being able to lie in the region it tests them in (``_separated``): rows
    ``(i, j, t, sure)`` of ``out``, ``sure`` where it must be true (``_centre_inside``), after
    which the pair has no more rows. Returns how many (-1: ``out`` is full)."""
    count = 0
    for i in range(n - 1):
        a = cars[i]
        for j in range(i + 1, n):
            b = cars[j]
            for t in range(px.shape[1]):
                dx, dy = px[j, t] - px[i, t], py[j, t] - py[i, t]
                if math.sqrt(dot2(dx, dy, dx, dy)) > a.length:
                    continue
                # has_corner_inside(r1, r2) rotates r1's corners by +heading_1 but tests them in
                # r2 turned by -heading_2 (point_in_rotated_rectangle applies R(+angle) to the
                # offset), and the other way round
                la, wa, lb, wb = 1.5 * a.length, 0.9 * a.width, 1.5 * b.length, 0.9 * b.width
                if (_separated(px[i, t], py[i, t], ph[i, t], la, wa,
                               px[j, t], py[j, t], -ph[j, t], lb, wb)
                        and _separated(px[j, t], py[j, t], ph[j, t], lb, wb,
                                       px[i, t], py[i, t], -ph[i, t], la, wa)):
                    continue
                if count == len(out):
                    return -1
                sure = (_centre_inside(px[i, t], py[i, t], px[j, t], py[j, t], ph[j, t], lb, wb)
                        or _centre_inside(px[j, t], py[j, t], px[i, t], py[i, t], ph[i, t],
                                          la, wa))
                out[count, 0], out[count, 1], out[count, 2], out[count, 3] = i, j, t, sure
                count += 1
                if sure:
                    break
    return count
