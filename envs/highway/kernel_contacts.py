"""Contacts on the kernels: collisions (``Road.step``'s ``handle_collisions``) and the
conservative filters in front of highway-env's own exact tests (``RegulatedRoad``'s conflict test).

A filter may only skip a test whose answer it knows with a margin (``MARGIN``) far above rounding
error, so that it holds on a machine whose numpy the kernels do not reproduce too; what it cannot
decide runs highway-env's own code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from roadmimic.envs.highway.kernel_arith import OBSTACLE, dot2, gemm2

# What every filter gives away: work is skipped only when a bound computed in another order misses
# the exact test by more than this. Rounding at the 20 km a road may span is ~1e-11 m.
MARGIN = 1e-6  # [m]


@njit(cache=True)
def _apart(cars, dt, a, b):
    """``apart`` for cars ``a`` and ``b`` as they move by ``speed * dt``: a separating axis proves
    that ``utils.are_polygons_intersecting`` finds neither intersecting nor about to intersect."""
    ca, sa = math.cos(cars[a].heading), math.sin(cars[a].heading)
    cb, sb = math.cos(cars[b].heading), math.sin(cars[b].heading)
    la, wa = cars[a].length / 2, cars[a].width / 2
    lb, wb = cars[b].length / 2, cars[b].width / 2
    dx, dy = cars[a].x - cars[b].x, cars[a].y - cars[b].y
    vx = cars[a].speed * ca * dt - cars[b].speed * cb * dt
    vy = cars[a].speed * sa * dt - cars[b].speed * sb * dt
    return apart(dx, dy, vx, vy, ca, sa, la, wa, cb, sb, lb, wb)


@njit(cache=True)
def apart(dx, dy, vx, vy, ca, sa, la, wa, cb, sb, lb, wb):
    """Two rectangles (centre offset ``dx, dy``; half-lengths, half-widths, heading cosines and
    sines) apart by more than ``MARGIN`` on one of their four edge normals, after the relative
    displacement ``vx, vy`` is taken off the gap (zero: the rectangles as they stand).

    As a collision filter (``vx, vy``: the relative displacement in one frame), it proves that
    ``utils.are_polygons_intersecting``, which tests the same axes, must return neither
    intersecting nor will-intersect: highway-env sets both flags false on that axis and never
    sets them back, so ``handle_collisions`` does nothing."""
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


# --- conflicts (RegulatedRoad.is_conflict_possible) ---------------------------------------------


@njit(cache=True)
def _separated(xa, ya, ha, la, wa, xb, yb, hb, lb, wb):
    """Rectangles (centre, length, width, heading) apart by more than ``MARGIN`` on one of their
    edge normals: no point of one is in the other."""
    ca, sa, cb, sb = math.cos(ha), math.sin(ha), math.cos(hb), math.sin(hb)
    return apart(xa - xb, ya - yb, 0.0, 0.0, ca, sa, la / 2, wa / 2, cb, sb, lb / 2, wb / 2)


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
