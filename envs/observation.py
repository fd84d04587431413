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
        n_a = len(sim_ids)
        out = np.zeros((n_a, self.size), dtype=np.float32)
        if n_a == 0:
            return out
        recs = [snap.records[s] for s in sim_ids]
        ego = {
            "speed": np.array([r["speed"] for r in recs]) / self.vscale,
            "accel": np.array([r["accel"] for r in recs]) / self.ascale,
            "heading": wrap_angle(np.array([r["heading"] - snap.lane_heading[s]
                                            for r, s in zip(recs, sim_ids)])) / np.pi,
            "lane_offset": np.array([r["lane_offset"] for r in recs]) / LANE_WIDTH,
            "left_lane": np.array([snap.side_lanes[s][0] for s in sim_ids], dtype=float),
            "right_lane": np.array([snap.side_lanes[s][1] for s in sim_ids], dtype=float),
        }
        for j, name in enumerate(self.ego_features):
            out[:, j] = ego[name]
        if self.k and len(snap.ids):
            self._neighbours(snap, sim_ids, recs, out[:, len(self.ego_features):])
        np.clip(out, -OBS_BOUND, OBS_BOUND, out=out)
        return out

    def _neighbours(self, snap: Snapshot, sim_ids: list[str], recs: list[KinematicRecord],
                    out: np.ndarray) -> None:
        ex = np.array([[r["x"], r["y"]] for r in recs])
        eh = np.array([r["heading"] for r in recs])
        ev = np.array([r["speed"] for r in recs])
        c, s = np.cos(eh)[:, None], np.sin(eh)[:, None]
        rel = snap.xy[None, :, :] - ex[:, None, :]
        dx = c * rel[..., 0] + s * rel[..., 1]
        dy = -s * rel[..., 0] + c * rel[..., 1]
        vx = snap.speed * np.cos(snap.heading)
        vy = snap.speed * np.sin(snap.heading)
        rvx = vx[None, :] - (ev * np.cos(eh))[:, None]
        rvy = vy[None, :] - (ev * np.sin(eh))[:, None]
        dvx = c * rvx + s * rvy
        dvy = -s * rvx + c * rvy
        dist = np.hypot(dx, dy)
        row_of = {sid: i for i, sid in enumerate(snap.ids)}
        own = np.array([row_of.get(sid, -1) for sid in sim_ids])
        mask = ~snap.visible[None, :] | (dist > self.radius)
        has_row = own >= 0
        mask[np.nonzero(has_row)[0], own[has_row]] = True
        dist = np.where(mask, np.inf, dist)
        k = min(self.k, dist.shape[1])
        order = np.argsort(dist, axis=1, kind="stable")[:, :k]
        rows = np.arange(len(sim_ids))[:, None]
        present = np.isfinite(dist[rows, order])
        feats = {
            "present": present.astype(float),
            "dx": dx[rows, order] / self.dscale,
            "dy": dy[rows, order] / self.dscale,
            "dvx": dvx[rows, order] / self.vscale,
            "dvy": dvy[rows, order] / self.vscale,
            "heading": wrap_angle(snap.heading[order] - eh[:, None]) / np.pi,
        }
        width = len(self.neighbour_features)
        for j, name in enumerate(self.neighbour_features):
            out[:, j:k * width:width] = np.where(present, feats[name], 0.0)
