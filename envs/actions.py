"""The two action modes (docs/architecture.md#the-agent-api) and the translation between
actions and commands.

A *command* is what a backend executes for one policy step: ``(acceleration [m/s^2], lateral)``
where ``lateral`` is a lane change (+1 left, 0 keep, -1 right) in ``accel_lane`` mode and a steering
angle [rad, positive = left] in ``accel_steer`` mode. Experts produce commands too; ``encode`` turns
a command into the scenario's action (quantising acceleration to the nearest bin), so the action an
expert demonstrates is exactly the action a learner can take.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

Command = tuple[float, float]
_LANE_DELTA = {0: 1, 1: 0, 2: -1}  # accel_lane's second component: 0 left, 1 keep, 2 right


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
