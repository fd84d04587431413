"""Compiled kernels of the fast highway-env engine: one frame of ``road.act(); road.step(dt)`` on
the road's state as arrays (``envs.highway.traffic`` holds the arrays and runs the stages). This
module is their one entry point; they live by idea in four modules, each importing only those
before it:

| module | what |
|---|---|
| ``kernel_arith`` | the ``LANE`` and ``CAR`` rows; numpy's and Python's arithmetic on one number |
| ``kernel_lanes`` | lane coordinates and headings, the closest lane, predictions along routes |
| ``kernel_drivers`` | neighbours, IDM, MOBIL, commands and steering, ``Vehicle.step`` |
| ``kernel_contacts`` | collisions and the conservative filters (``MARGIN``) before exact tests |

Each kernel is the arithmetic of the highway-env function it names, line by line, with the same
floating-point operations in the same order (numba without ``fastmath``; what that guarantees is
in ``kernel_arith``), checked against highway-env 1.12 (``traffic.HIGHWAY_ENV_CHECKED``).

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

import hashlib
from pathlib import Path
from types import ModuleType

from numba.core.dispatcher import Dispatcher

from roadmimic.envs.highway import kernel_arith, kernel_contacts, kernel_drivers, kernel_lanes
from roadmimic.envs.highway.kernel_arith import (
    AGENT_LANE,
    AGENT_STEER,
    BACKGROUND,
    CAR,
    CIRCULAR,
    LANDMARK,
    LANE,
    OBSTACLE,
    SINE,
    STRAIGHT,
    clip,
    cos_sin,
    dot2,
    gemm2,
    not_zero,
    py_max,
    py_min,
    wrap_to_pi,
)
from roadmimic.envs.highway.kernel_contacts import (
    MARGIN,
    apart,
    collide,
    collision_candidates,
    conflict_candidates,
    pair_candidates,
)
from roadmimic.envs.highway.kernel_drivers import (
    acceleration,
    act,
    change_lane_policy,
    desired_gap,
    follow,
    free_road_bases,
    lane_distance,
    lane_neighbours,
    mobil,
    move,
    neighbours,
    reachable,
    steer_finish,
    steer_heading,
)
from roadmimic.envs.highway.kernel_lanes import (
    coordinates,
    heading_at,
    local_coordinates,
    locate,
    on_lane,
    predict,
    route_row,
    sine_slope,
)

MODULES = (kernel_arith, kernel_lanes, kernel_drivers, kernel_contacts)


def sources_digest(modules: tuple[ModuleType, ...] = MODULES) -> str:
    """A digest of the kernels' source files, all of them."""
    digest = hashlib.sha256()
    for module in modules:
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()


def share_cache_stamp(modules: tuple[ModuleType, ...] = MODULES) -> int:
    """Make numba's on-disk cache of every kernel depend on all the kernels' sources; returns how
    many kernels it stamped.

    numba keeps a kernel's compiled code while the kernel's own file is unchanged, but that code
    holds the kernels it calls from the other files too: after one of those changed, the stale
    code would run. So the stamp numba compares for each kernel (its file's time and size) is
    paired with ``sources_digest``, before any kernel is first called."""
    digest = sources_digest(modules)
    stamped = 0
    for module in modules:
        for value in vars(module).values():
            cache_file = getattr(getattr(value, "_cache", None), "_cache_file", None)
            if (not isinstance(value, Dispatcher) or value.py_func.__module__ != module.__name__
                    or not hasattr(cache_file, "_source_stamp")):
                continue  # not a cached kernel, or one of another module's
            stamp = cache_file._source_stamp
            if not (isinstance(stamp, tuple) and stamp[-1:] == (digest,)):
                cache_file._source_stamp = (stamp, digest)
            stamped += 1
    return stamped


share_cache_stamp()

__all__ = [
    "AGENT_LANE", "AGENT_STEER", "BACKGROUND", "CAR", "CIRCULAR", "LANDMARK", "LANE", "MARGIN",
    "MODULES", "OBSTACLE", "SINE", "STRAIGHT", "acceleration", "act", "apart", "change_lane_policy",
    "clip", "collide", "collision_candidates", "conflict_candidates", "coordinates", "cos_sin",
    "desired_gap", "dot2", "follow", "free_road_bases", "gemm2", "heading_at", "lane_distance",
    "lane_neighbours", "local_coordinates", "locate", "mobil", "move", "neighbours", "not_zero",
    "on_lane", "pair_candidates", "predict", "py_max", "py_min", "reachable", "route_row",
    "share_cache_stamp", "sine_slope", "sources_digest", "steer_finish", "steer_heading",
    "wrap_to_pi",
]
