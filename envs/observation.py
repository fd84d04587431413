"""Ego-centric observations built from kinematic state alone, identically for both simulators.

Each agent sees its own features (``observation.ego_features``) followed by the K nearest vehicles
within ``observation.radius`` (``observation.neighbour_features`` each), nearest first, in the ego
frame (x forward, y left). Absent neighbour slots are zeros with ``present = 0``. Positions are
divided by ``distance_scale``, speeds by ``speed_scale``, lane offset by the lane width, angles by
pi; the result is clipped to the observation box. All agents are computed in one vectorised pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from envs.records import LANE_WIDTH, KinematicRecord

OBS_BOUND = 10.0


@dataclass
class Snapshot:
    """The state a backend exposes after reset or a policy step.

    ``xy``, ``heading``, ``speed`` hold one row per vehicle that can be seen (``visible``) plus,
    for agents whose vehicle has just left the simulation, a last-known row invisible to others.
    """

    ids: list[str]
    xy: np.ndarray  # (N, 2)
    heading: np.ndarray  # (N,)
    speed: np.ndarray  # (N,)
    visible: np.ndarray  # (N,) bool
    records: dict[str, KinematicRecord] = field(default_factory=dict)  # by simulator id
    lane_heading: dict[str, float] = field(default_factory=dict)
    side_lanes: dict[str, tuple[bool, bool]] = field(default_factory=dict)  # (left, right) exist


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class ObservationBuilder:
    def __init__(self, obs_cfg: dict[str, Any], accel_range: tuple[float, float]):
        self.k = int(obs_cfg["neighbours"])
        self.radius = float(obs_cfg["radius"])
        self.ego_features = list(obs_cfg["ego_features"])
        self.neighbour_features = list(obs_cfg["neighbour_features"])
        self.dscale = float(obs_cfg["distance_scale"])
        self.vscale = float(obs_cfg["speed_scale"])
        self.ascale = float(max(abs(accel_range[0]), abs(accel_range[1])))
        self.size = len(self.ego_features) + self.k * len(self.neighbour_features)
        self.space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(self.size,), dtype=np.float32)

    def feature_names(self) -> list[str]:
        return list(self.ego_features) + [f"n{i}_{f}" for i in range(self.k)
                                           for f in self.neighbour_features]

    def build(self, snap: Snapshot, sim_ids: list[str]) -> np.ndarray:
        """Observations for ``sim_ids`` as an array (len(sim_ids), size)."""
        out = np.zeros((len(sim_ids), self.size), dtype=np.float32)
        if not sim_ids:
            return out
        # One array of everything the agents contribute; columns as in _EGO_COLUMNS.
        ego = np.array([(r["x"], r["y"], r["heading"], r["speed"], r["accel"], r["lane_offset"],
                         snap.lane_heading[s], *snap.side_lanes[s])
                        for r, s in ((snap.records[s], s) for s in sim_ids)], dtype=float)
        for j, name in enumerate(self.ego_features):
            out[:, j] = self._ego_feature(name, ego)
        if self.k and len(snap.ids):
            self._neighbours(snap, sim_ids, ego, out[:, len(self.ego_features):])
        np.clip(out, -OBS_BOUND, OBS_BOUND, out=out)
        return out

    def _ego_feature(self, name: str, ego: np.ndarray) -> np.ndarray:
        if name == "speed":
            return ego[:, 3] / self.vscale
        if name == "accel":
            return ego[:, 4] / self.ascale
        if name == "heading":
            return wrap_angle(ego[:, 2] - ego[:, 6]) / np.pi
        if name == "lane_offset":
            return ego[:, 5] / LANE_WIDTH
        return ego[:, 7] if name == "left_lane" else ego[:, 8]

    def _neighbours(self, snap: Snapshot, sim_ids: list[str], ego: np.ndarray,
                    out: np.ndarray) -> None:
        # Few, small array operations (this runs every step): pick the K nearest by distance in the
        # world frame, then rotate only those K into the ego frame.
        rel = snap.xy[None, :, :] - ego[:, None, :2]
        d2 = np.einsum("ijk,ijk->ij", rel, rel)
        if not snap.visible.all():
            d2[:, ~snap.visible] = np.inf
        d2[d2 > self.radius ** 2] = np.inf
        row_of = {sid: i for i, sid in enumerate(snap.ids)}
        for i, sid in enumerate(sim_ids):  # an agent is not its own neighbour
            if sid in row_of:
                d2[i, row_of[sid]] = np.inf
        k = min(self.k, d2.shape[1])
        order = np.argsort(d2, axis=1, kind="stable")[:, :k]
        rows = np.arange(len(sim_ids))[:, None]
        present = np.isfinite(d2[rows, order])
        cos, sin = np.cos(ego[:, 2:3]), np.sin(ego[:, 2:3])
        names = self.neighbour_features
        feats = np.empty((len(sim_ids), k, len(names)))
        if "dx" in names or "dy" in names:
            near = rel[rows, order]
            rx, ry = near[..., 0], near[..., 1]
            if "dx" in names:
                feats[..., names.index("dx")] = (cos * rx + sin * ry) / self.dscale
            if "dy" in names:
                feats[..., names.index("dy")] = (cos * ry - sin * rx) / self.dscale
        if "dvx" in names or "dvy" in names:
            speed, heading = snap.speed[order], snap.heading[order]
            rvx = speed * np.cos(heading) - ego[:, 3:4] * cos
            rvy = speed * np.sin(heading) - ego[:, 3:4] * sin
            if "dvx" in names:
                feats[..., names.index("dvx")] = (cos * rvx + sin * rvy) / self.vscale
            if "dvy" in names:
                feats[..., names.index("dvy")] = (cos * rvy - sin * rvx) / self.vscale
        if "heading" in names:
            feats[..., names.index("heading")] = wrap_angle(
                snap.heading[order] - ego[:, 2:3]) / np.pi
        if "present" in names:
            feats[..., names.index("present")] = present
        feats *= present[..., None]
        out[:, :k * len(names)] = feats.reshape(len(sim_ids), -1)
