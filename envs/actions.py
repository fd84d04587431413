"""The two action modes (docs/architecture.md#the-agent-api) and the translation between
actions and commands.

A *command* is what a backend executes for one policy step: ``(acceleration [m/s^2], lateral)``
where ``lateral`` is a lane change (+1 left, 0 keep, -1 right) in ``accel_lane`` mode and a steering
angle [rad, positive = left] in ``accel_steer`` mode. Experts produce commands too; ``encode`` turns
a command into the scenario's action (quantising acceleration to the nearest bin), so the action an
expert demonstrates is exactly the action a learner can take.

How far apart two actions are is measured on their commands, in physical units
(``command_errors``: |Δa| in m/s², lane mismatch, |Δδ| in rad), and a *mistake* is an error past
the tolerances of ``action_mistakes``; a lane change toward a side where the road has no lane is
compared as what the simulator makes of it, a keep (``possible_lane_changes``). The benchmark's
covariate-shift loss and J(t) (``bench.scoring.evaluation``) and DAgger's choice of round use
these, so they live here, below both.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

Command = tuple[float, float]
_LANE_DELTA = {0: 1, 1: 0, 2: -1}  # accel_lane's second component: 0 left, 1 keep, 2 right
MODES = ("accel_lane", "accel_steer")
ACCEL_TOLERANCE = 0.75  # [m/s^2] see action_mistakes
STEER_TOLERANCE = 0.05  # [rad] see action_mistakes


class ActionCodec:
    """Action space of a scenario and the action <-> command translation."""

    def __init__(self, action_cfg: dict[str, Any]):
        self.mode: str = action_cfg["mode"]
        lo, hi = (float(v) for v in action_cfg["accel_range"])
        self.accel_range = (lo, hi)
        if self.mode == "accel_lane":
            self.accel_values = np.linspace(lo, hi, int(action_cfg["accel_bins"]))
            self._accel_list: list[float] = self.accel_values.tolist()
            self.space: spaces.Space = spaces.MultiDiscrete([len(self.accel_values), 3])
        else:
            self.steer_max = float(action_cfg["steer_max"])
            self.space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def decode(self, action: Any) -> Command:
        a = np.asarray(action)
        if self.mode == "accel_lane":
            # the bounds check by hand: MultiDiscrete.contains costs ~20 us per agent per step
            if a.shape != (2,):
                i = j = -1
            elif a.dtype.kind in "iu":  # the usual case, e.g. the expert's labels: no copy
                i, j = a.tolist()
            else:
                i, j = a.astype(np.int64).tolist()
            if not (0 <= i < len(self._accel_list) and 0 <= j < 3):
                raise ValueError(f"action {action!r} is not in {self.space}")
            return self._accel_list[i], float(_LANE_DELTA[j])
        a = np.clip(a.astype(np.float64).reshape(2), -1.0, 1.0)
        lo, hi = self.accel_range
        return float(lo + (a[0] + 1.0) * 0.5 * (hi - lo)), float(a[1] * self.steer_max)

    def commands(self, actions: np.ndarray) -> np.ndarray:
        """``decode`` of many actions at once: rows of actions -> (N, 2) float commands
        ``(acceleration [m/s^2], lateral)``, for metrics in physical units. Out-of-range bins
        are refused as ``decode`` refuses them; Box actions are clipped as ``decode`` clips."""
        a = np.asarray(actions).reshape(len(actions), -1)
        out = np.empty((len(a), 2))
        if a.shape[1] != 2:
            raise ValueError(f"actions of shape {a.shape[1:]} are not in {self.space}")
        if self.mode == "accel_lane":
            i, j = a[:, 0].astype(np.int64), a[:, 1].astype(np.int64)
            bad = (i < 0) | (i >= len(self.accel_values)) | (j < 0) | (j > 2)
            if bad.any():
                raise ValueError(f"action {a[bad][0].tolist()} is not in {self.space}")
            out[:, 0] = self.accel_values[i]
            out[:, 1] = 1 - j  # 0 left (+1), 1 keep (0), 2 right (-1): _LANE_DELTA
            return out
        a = np.clip(a.astype(np.float64), -1.0, 1.0)
        lo, hi = self.accel_range
        out[:, 0] = lo + (a[:, 0] + 1.0) * 0.5 * (hi - lo)
        out[:, 1] = a[:, 1] * self.steer_max
        return out

    def encode(self, command: Command) -> np.ndarray:
        accel, lateral = command
        if self.mode == "accel_lane":
            bin_ = int(np.argmin(np.abs(self.accel_values - accel)))
            lane = {1: 0, 0: 1, -1: 2}[int(np.sign(lateral))]
            return np.array([bin_, lane], dtype=np.int64)
        lo, hi = self.accel_range
        a = 2.0 * (np.clip(accel, lo, hi) - lo) / (hi - lo) - 1.0
        s = np.clip(lateral / self.steer_max, -1.0, 1.0)
        return np.array([a, s], dtype=np.float32)

    def constant_velocity(self) -> np.ndarray:
        """Zero acceleration (the nearest bin), keep lane / straight wheels."""
        return self.encode((0.0, 0.0))

    def errors(self, actions: np.ndarray, labels: np.ndarray,
               expert_commands: np.ndarray | None = None,
               side_lanes: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """``command_errors`` of ``actions`` against the expert's: its unquantised
        ``expert_commands`` (N, 2) where known (``envs.Expert.last_commands``), else its
        ``labels`` decoded. Against the unquantised command a learner in the bin next to the
        expert's is not wrong when the expert's acceleration lies near the edge between them.
        ``side_lanes`` (N, 2): whether each state has a lane to the left and to the right
        (``possible_lane_changes``)."""
        expert = self.commands(labels) if expert_commands is None else self.clip(expert_commands)
        return command_errors(self.commands(actions), expert, self.mode, side_lanes)

    def clip(self, commands: np.ndarray) -> np.ndarray:
        """Commands (N, 2) held to what an action can express: acceleration within
        ``accel_range``, steering within ``steer_max`` (an expert may ask for more; its action,
        as ``encode`` makes it, cannot)."""
        out = np.array(commands, dtype=float).reshape(-1, 2)
        out[:, 0] = np.clip(out[:, 0], *self.accel_range)
        if self.mode == "accel_steer":
            out[:, 1] = np.clip(out[:, 1], -self.steer_max, self.steer_max)
        return out

    def mistakes(self, actions: np.ndarray, labels: np.ndarray,
                 expert_commands: np.ndarray | None = None,
                 side_lanes: np.ndarray | None = None) -> np.ndarray:
        """Per row, is ``actions`` a mistake against the expert's (``action_mistakes``)?"""
        return action_mistakes(self.errors(actions, labels, expert_commands, side_lanes))


def possible_lane_changes(lateral: np.ndarray, side_lanes: np.ndarray) -> np.ndarray:
    """``accel_lane``'s lane changes (+1 left, 0 keep, -1 right) as the road allows them: one
    toward a side with no lane (``side_lanes`` (N, 2): a lane to the left, to the right; the
    env's ``info["side_lanes"]``) is a keep, which is what the simulators make of it (highway-env
    clips the target lane, the SUMO backend ignores it). So a learner that asks for a change on
    a one-lane road drives as the expert's keep does, and is not wrong there."""
    lane, room = np.rint(np.asarray(lateral, dtype=float)), np.asarray(side_lanes, dtype=bool)
    allowed = ((lane > 0) & room[:, 0]) | ((lane < 0) & room[:, 1])
    return np.where(allowed, lane, 0.0)


def command_errors(learner: np.ndarray, expert: np.ndarray, mode: str,
                   side_lanes: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-step error between two actions, in physical units.

    Exact agreement of quantised actions counts a 0.1 m/s² difference at a bin edge as a full
    mistake and a 5 m/s² one as no worse; these errors say how far apart the two commands are.

    Args:
        learner: (N, 2) commands ``(acceleration [m/s²], lateral)`` as ``envs.actions`` decodes
            actions (``ActionCodec.commands``); lateral is the lane change (+1 left, 0 keep, -1
            right) in ``accel_lane`` mode and the steering angle [rad] in ``accel_steer``.
        expert: the expert's commands at the same states.
        mode: ``accel_lane`` or ``accel_steer``.
        side_lanes: (N, 2) whether each state has a lane to the left and to the right, where
            known: lane changes are compared as the road allows them
            (``possible_lane_changes``); without it, as commanded.

    Returns:
        ``accel``: |Δa| [m/s²]; with ``accel_lane`` also ``lane``: 1.0 where the lane actions
        differ, else 0.0; with ``accel_steer`` also ``steer``: |Δδ| [rad]. Each a length-N array.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    a, e = (np.asarray(c, dtype=float).reshape(-1, 2) for c in (learner, expert))
    if a.shape != e.shape:
        raise ValueError(f"learner has {len(a)} commands, expert has {len(e)}")
    out = {"accel": np.abs(a[:, 0] - e[:, 0])}
    if mode == "accel_lane":
        lane_a, lane_e = np.rint(a[:, 1]), np.rint(e[:, 1])
        if side_lanes is not None:
            room = np.asarray(side_lanes, dtype=bool).reshape(-1, 2)
            if len(room) != len(a):
                raise ValueError(f"{len(a)} commands, side lanes for {len(room)}")
            lane_a, lane_e = possible_lane_changes(lane_a, room), possible_lane_changes(lane_e,
                                                                                      room)
        out["lane"] = (lane_a != lane_e).astype(float)
    else:
        out["steer"] = np.abs(a[:, 1] - e[:, 1])
    return out


def action_mistakes(errors: dict[str, np.ndarray], *, accel_tolerance: float = ACCEL_TOLERANCE,
                    steer_tolerance: float = STEER_TOLERANCE) -> np.ndarray:
    """Per step, is the action a mistake: |Δa| > ``accel_tolerance``, a lane mismatch, or
    |Δδ| > ``steer_tolerance`` (``errors`` from ``command_errors``)?

    The tolerances (module constants; every metric built on mistakes uses these):

    - ``ACCEL_TOLERANCE = 0.75 m/s²``, against the expert's unquantised acceleration (both
      experts compute a continuous one and quantise it to a bin: the nearest on highway-env, the
      nearest safe one on SUMO). On the default ``accel_lane`` grid (10 bins 1 m/s² apart over
      [-6, 3]) the nearest bin is always within it (≤ 0.5 m/s²), the next bin only when the
      expert's acceleration lies within 0.25 m/s² of the edge between them — a 0.1 m/s²
      difference at a bin edge is not a mistake — and a whole bin off the expert's bin centre
      is one. Held for a 0.5 s policy step, 0.75 m/s² changes the speed by 0.375 m/s. It is
      under the gentlest expert's whole acceleration (the ring's IDM a = 1 m/s²), so standing
      still where the expert pulls away counts.
    - ``STEER_TOLERANCE = 0.05 rad`` (a sixth of the default ``steer_max`` of 0.3 rad): on
      highway-env's kinematic bicycle (``Vehicle.step``: slip β = arctan(tan δ / 2), yaw rate
      v sin β / (L / 2)) a 5 m car at 25 m/s turns 0.25 rad/s faster, i.e. 0.025 rad of heading
      per 0.1 s policy step; held for a second that is 3 m of lateral drift, most of a lane.

    A float margin of 1e-9 keeps a difference of exactly one tolerance (one bin) within it.
    """
    wrong = np.asarray(errors["accel"]) > accel_tolerance + 1e-9
    if "lane" in errors:
        wrong = wrong | (np.asarray(errors["lane"]) > 0)
    if "steer" in errors:
        wrong = wrong | (np.asarray(errors["steer"]) > steer_tolerance + 1e-9)
    return wrong
