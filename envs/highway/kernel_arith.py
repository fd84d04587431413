"""The fast engine's arrays and its arithmetic on one number (``envs.highway.kernels``): the
``LANE`` and ``CAR`` row types, and numpy's and Python's operations as numba computes them, bit for
bit.

Numba compiles without ``fastmath``, so ``+ - * /`` and ``sqrt`` are IEEE-exact and nothing is
contracted or reassociated; ``math.cos``/``math.sin`` call the C library, as numpy's float64
``cos``/``sin`` do; ``np.dot`` of two 2-vectors and ``@`` are numpy's BLAS kernels, whose rounding
depends on the kernel OpenBLAS picks for the CPU: on the one ``core.numerics`` pins, ``ddot`` is
unfused (``dot2``) and ``dgemm`` fused (``gemm2``). Which of these hold on the running machine is
checked once (``traffic.calibrated``) before the kernels are used.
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
