"""Ego-centric observations built from kinematic state alone, identically for both simulators.

Each agent sees its own features (``observation.ego_features``) followed by the K nearest vehicles
within ``observation.radius`` (``observation.neighbour_features`` each), nearest first, in the ego
frame (x forward, y left). Absent neighbour slots are zeros with ``present = 0``. Positions are
divided by ``distance_scale``, speeds by ``speed_scale``, lane offset by the lane width, angles by
pi; the result is clipped to the observation box.

Opt-in blocks (``observation.<option>: true``; layouts in ``OPTION_LAYOUT``) follow, in that
order, for what the experts act on and the nearest-neighbour block leaves implicit: the leader and
follower in the own and each side lane with gaps along the lane (IDM's and MOBIL's inputs) and
their lateral speed (a lane change in progress); whether the own lane ends, how far ahead and on
which side to leave it; the route's next and final turn; the next traffic light (SUMO); what the
junction rules see and the leader on the lane driven for (highway-env). Backends fill
``Snapshot.extras`` with raw values (metres, m/s, flags) only for options that are on, so with
every option off the observation (and the scenario's hash) is that of the blocks alone.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from roadmimic.envs.records import LANE_WIDTH, KinematicRecord
from roadmimic.envs.scenario import EGO_FEATURES, NEIGHBOUR_FEATURES, OBSERVATION_OPTIONS

OBS_BOUND = 10.0
LANE_SLOTS = ("leader", "follower", "left_leader", "left_follower", "right_leader",
              "right_follower")
# Per option, its values in order with their unit: "m" is divided by distance_scale, "m/s" by
# speed_scale, "1" (flags, signs, sines and cosines) kept as it is. Absent slots are all zeros.
OPTION_LAYOUT: dict[str, tuple[tuple[str, str], ...]] = {
    "lane_neighbours": tuple((f"{slot}_{name}", unit) for slot in LANE_SLOTS
                             for name, unit in (("present", "1"), ("gap", "m"), ("dv", "m/s"),
                                                ("lateral_speed", "m/s"))),
    "lane_end": (("lane_ends", "1"), ("lane_end_distance", "m"), ("lane_end_side", "1")),
    "route": (("next_turn_sin", "1"), ("next_turn_cos", "1"), ("final_turn_sin", "1"),
              ("final_turn_cos", "1"), ("lane_remaining", "m")),
    "signals": (("signal_red", "1"), ("signal_yellow", "1"), ("signal_distance", "m")),
    "junction": (("yield_ahead", "1"), ("yield_distance", "m"), ("yield_conflict", "1"),
                 ("crossing_ahead", "1"), ("crossing_distance", "m"), ("crossing_conflict", "1"),
                 ("path_leader_present", "1"), ("path_leader_gap", "m"),
                 ("path_leader_dv", "m/s")),
    "target_lane": (("target_leader_present", "1"), ("target_leader_gap", "m"),
                    ("target_leader_dv", "m/s")),
}
"""Raw values per option, as the backends compute them (``Snapshot.extras``):

- ``lane_neighbours``, per slot of ``LANE_SLOTS`` (left/right in the ego's frame): present, the
  bumper-to-bumper gap along the lane [m] (as IDM measures it), the other's speed minus the
  ego's [m/s], and the other's speed across its own lane [m/s, + left].
- ``lane_end``: 1 if the own lane ends ahead (an obstacle closes it, or it leaves the route),
  the distance to its end [m], the side to leave it by (+1 left, -1 right, 0 none).
- ``route``: sine and cosine of the heading change from here to the start of the next road of
  the route, and to its end; the distance left on the current lane [m].
- ``signals``: 1 if the next traffic light ahead is red, 1 if yellow, its distance [m].
- ``junction`` (highway-env): 1 if a road of higher priority joins ours at the next node, the
  distance to that node [m], 1 if a priority vehicle is there or arrives there about when we do;
  1 if the line of a crossing is ahead within stopping reach, its distance [m], 1 if a vehicle
  inside the crossing or approaching it with priority is predicted to meet our path; inside a
  crossing, the vehicle ahead whose path meets ours: present, gap [m], its speed minus ours [m/s].
- ``target_lane`` (highway-env): where the lane the vehicle drives for is not its own (near the
  end of a road highway-env has moved it to the next road's lane; during a lane change, the side
  lane), the leader IDM follows there too: present, the gap IDM measures [m, bumper to bumper],
  its speed minus ours [m/s]. The next road's lane is searched by position, so its leader is
  often a car on a lane that joins or crosses it, which no other block reports.
"""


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
    # by simulator id, the opt-in blocks' raw values (OPTION_LAYOUT); empty when none is on
    extras: dict[str, dict[str, tuple[float, ...]]] = field(default_factory=dict)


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
        self._pick_ego = _picker([EGO_FEATURES.index(f) for f in self.ego_features])
        self._pick = _picker([NEIGHBOUR_FEATURES.index(f) for f in self.neighbour_features])
        self.options = [o for o in OBSERVATION_OPTIONS if obs_cfg.get(o)]
        units = {"m": 1.0 / self.dscale, "m/s": 1.0 / self.vscale, "1": 1.0}
        self._scales = {o: [units[u] for _, u in OPTION_LAYOUT[o]] for o in self.options}
        self.size = (len(self.ego_features) + self.k * len(self.neighbour_features)
                     + sum(len(OPTION_LAYOUT[o]) for o in self.options))
        self.space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(self.size,), dtype=np.float32)

    def feature_names(self) -> list[str]:
        return (list(self.ego_features)
                + [f"n{i}_{f}" for i in range(self.k) for f in self.neighbour_features]
                + [name for o in self.options for name, _ in OPTION_LAYOUT[o]])

    def build(self, snap: Snapshot, sim_ids: list[str]) -> np.ndarray:
        """Observations for ``sim_ids`` as an array (len(sim_ids), size)."""
        if not sim_ids:
            return np.zeros((0, self.size), dtype=np.float32)
        # Plain Python floats per agent, one array at the end: with a few agents and a few dozen
        # vehicles, each numpy call costs more than the arithmetic it does. math.cos/sin/% give
        # the same doubles as numpy's, so the values are those of the vectorised formulation.
        xs, ys = snap.xy[:, 0].tolist(), snap.xy[:, 1].tolist()
        headings, speeds = snap.heading.tolist(), snap.speed.tolist()
        hidden = [j for j, v in enumerate(snap.visible.tolist()) if not v]
        row_of = {sid: j for j, sid in enumerate(snap.ids)}
        rows = []
        for sid in sim_ids:
            r = snap.records[sid]
            row = self._ego(r, snap.lane_heading[sid], snap.side_lanes[sid])
            if self.k and xs:
                row += self._neighbours(r, row_of.get(sid), hidden, xs, ys, headings, speeds)
            if self.options:
                row += self._options(snap.extras.get(sid, {}), len(row))
            rows.append(row)
        out = np.zeros((len(sim_ids), self.size), dtype=np.float32)
        out[:, :len(rows[0])] = rows
        np.clip(out, -OBS_BOUND, OBS_BOUND, out=out)
        return out

    def _ego(self, r: KinematicRecord, lane_heading: float, side: tuple[bool, bool]
             ) -> list[float]:
        return list(self._pick_ego((
            r["speed"] / self.vscale, r["accel"] / self.ascale,
            _wrap(r["heading"] - lane_heading) / math.pi, r["lane_offset"] / LANE_WIDTH,
            float(side[0]), float(side[1]))))

    def _neighbours(self, r: KinematicRecord, own: int | None, hidden: list[int],
                    xs: list[float], ys: list[float], headings: list[float],
                    speeds: list[float]) -> list[float]:
        """The K nearest vehicles' features, flattened (``neighbour_features`` per vehicle)."""
        ex, ey, eh, ev = r["x"], r["y"], r["heading"], r["speed"]
        r2, inf = self.radius ** 2, math.inf
        d2 = [(x - ex) * (x - ex) + (y - ey) * (y - ey) for x, y in zip(xs, ys)]
        for j in hidden:  # last-known rows of vehicles that just left
            d2[j] = inf
        if own is not None:  # an agent is not its own neighbour
            d2[own] = inf
        # nearest first; sorted() is stable, so ties go by row
        near = sorted((j for j, d in enumerate(d2) if d <= r2), key=d2.__getitem__)[:self.k]
        cos, sin = math.cos(eh), math.sin(eh)
        vx, vy = ev * cos, ev * sin
        dscale, vscale, pick = self.dscale, self.vscale, self._pick
        values: list[float] = []
        for j in near:
            rx, ry = xs[j] - ex, ys[j] - ey
            h, v = headings[j], speeds[j]
            rvx, rvy = v * math.cos(h) - vx, v * math.sin(h) - vy
            values += pick((1.0,  # in NEIGHBOUR_FEATURES order: present, dx, dy, dvx, dvy, heading
                            (cos * rx + sin * ry) / dscale, (cos * ry - sin * rx) / dscale,
                            (cos * rvx + sin * rvy) / vscale, (cos * rvy - sin * rvx) / vscale,
                            _wrap(h - eh) / math.pi))
        values += [0.0] * (len(self.neighbour_features) * (self.k - len(near)))  # absent slots
        return values


    def _options(self, extras: dict[str, tuple[float, ...]], start: int) -> list[float]:
        """The opt-in blocks after ``start`` values (the neighbour block may have been skipped:
        its slots are zeros), scaled; an option the backend gave nothing for is zeros."""
        values = [0.0] * (self.size - sum(len(OPTION_LAYOUT[o]) for o in self.options) - start)
        for option in self.options:
            raw = extras.get(option)
            scales = self._scales[option]
            values += ([v * c for v, c in zip(raw, scales)] if raw is not None
                       else [0.0] * len(scales))
        return values


def _wrap(a: float) -> float:
    """``wrap_angle`` for one float (Python's % rounds like numpy's remainder)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _picker(columns: list[int]) -> Callable[[tuple[float, ...]], tuple[float, ...]]:
    """``columns`` of a tuple, as a tuple (``operator.itemgetter``, which returns a bare item for
    a single column)."""
    if len(columns) > 1:
        return operator.itemgetter(*columns)
    return lambda t: tuple(t[c] for c in columns)
