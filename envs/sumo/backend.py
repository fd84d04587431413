"""``SumoBackend``: one libsumo simulation of a resolved scenario split (``envs.base.Backend``).

libsumo runs SUMO inside this process, and SUMO allows exactly one simulation per process: the
first reset calls ``libsumo.start``, later resets ``libsumo.load``, ``close`` ends it, and a second
backend that would run at the same time is refused (use subprocesses to run SUMO envs in parallel).

Controlled vehicles have SUMO's safety checks switched off (``vehicle.setSpeedMode(id, 32)``: no
safe speed, no acceleration bounds, no right of way, no red lights; ``setLaneChangeMode(id, 0)``: no
own lane changes, requested ones done regardless of others) and collisions are detected
(``--collision.action remove --collision.check-junctions --collision.mingap-factor 0``: physical
contact, on lanes and in junctions), so a bad policy really crashes. SUMO keeps vehicles on
lanes, so ``off_road`` is always False and no vehicle ends with ``off_road``.

A command ``(acceleration, lane change)`` is held for one policy step: ``vehicle.setAcceleration``
for ``policy_step`` seconds (SUMO ramps the speed linearly and never below 0) and, for a lane change
that exists, ``vehicle.changeLane``. The policy step runs as one ``simulation.step(t)`` call (all
SUMO steps in C++); departures, arrivals and collisions of every SUMO step in between come from the
simulation subscription, and vehicle states from ``vehicle.getAllSubscriptionResults``.
"""

from __future__ import annotations

import math
import weakref
from bisect import bisect_right
from typing import Any

import libsumo
import numpy as np

from roadmimic.core import outputs
from roadmimic.envs.actions import Command
from roadmimic.envs.base import Backend
from roadmimic.envs.observation import Snapshot
from roadmimic.envs.records import KinematicRecord
from roadmimic.envs.scenario import OBSERVATION_OPTIONS, Scenario
from roadmimic.envs.sumo.demand import EXPERT_TYPE, VEHICLE_LENGTH, Demand, generate
from roadmimic.envs.sumo.network import Network, build_network

# SUMO speed mode 32 = only bit 5 set: every safety check off, and right of way inside
# intersections disregarded too (SUMO docs, "speed mode").
UNSAFE_SPEED_MODE = 32
POS, ANGLE, SPEED = libsumo.VAR_POSITION, libsumo.VAR_ANGLE, libsumo.VAR_SPEED
ACCEL, LANE_ID = libsumo.VAR_ACCELERATION, libsumo.VAR_LANE_ID
LANE_POS, LANE_LAT, LEADER = (libsumo.VAR_LANEPOSITION, libsumo.VAR_LANEPOSITION_LAT,
                              libsumo.VAR_LEADER)
BACKGROUND_VARS = (POS, ANGLE, SPEED)
# lane index and lane count come from the lane id (cached); all controlled share the expert vType
CONTROLLED_VARS = (POS, ANGLE, SPEED, ACCEL, LANE_ID, LANE_POS, LANE_LAT, LEADER)
DEG = math.pi / 180.0
SIM_VARS = (libsumo.VAR_DEPARTED_VEHICLES_IDS, libsumo.VAR_ARRIVED_VEHICLES_IDS,
            libsumo.VAR_COLLIDING_VEHICLES_IDS)

_active: SumoBackend | None = None  # the one backend allowed to own libsumo in this process


def ensure_libsumo_free(owner: Any) -> None:
    """Raise the one-simulation error if a backend other than ``owner`` runs in this process."""
    if _active is not None and _active is not owner:
        raise RuntimeError(
            "libsumo allows one simulation per process and another SumoBackend here is still open; "
            "close it first, or run each SUMO env in its own process (e.g. SB3 SubprocVecEnv, "
            "multiprocessing, Ray workers)")


def claim_libsumo(owner: Any) -> None:
    """Register ``owner`` as this process's libsumo user (or raise, see above)."""
    global _active
    ensure_libsumo_free(owner)
    _active = owner


def libsumo_busy() -> bool:
    """Whether a simulation owned by roadmimic runs in this process."""
    return _active is not None


def release_libsumo(owner: Any) -> None:
    global _active
    if _active is owner:
        _active = None


def sumo_args(net: Network, demand: Demand, cfg: dict[str, Any], seed: int) -> list[str]:
    """The SUMO command line (without the binary) shared by the backend and ``raw_benchmark``."""
    return ["-n", str(net.net_file), "-r", str(demand.route_file),
            "--step-length", str(cfg["timing"]["sim_step"]), "--seed", str(seed),
            # physical contact only (SUMO's default also flags gaps below minGap), on lanes and
            # inside junctions; both participants leave the simulation
            "--collision.action", "remove", "--collision.check-junctions",
            "--collision.mingap-factor", "0",
            "--time-to-teleport", "-1",  # a jam stays a jam; no vehicle jumps ahead
            "--default.action-step-length", str(cfg["timing"]["sim_step"]),
            "--no-step-log", "--no-warnings", "--duration-log.disable"]


class SumoBackend(Backend):
    """A scenario split on SUMO through libsumo (see the module docstring for the semantics)."""

    def __init__(self, cfg: dict[str, Any], scenario: Scenario, render_mode: str | None = None):
        super().__init__(cfg, scenario)
        # refuse early if another backend is running; the claim itself happens on reset, so envs
        # that are only built (e.g. to read their spaces) do not block each other
        ensure_libsumo_free(self)
        self.render_mode = render_mode
        self.net = build_network(cfg["road"])
        self.sim_step = float(cfg["timing"]["sim_step"])
        self.policy_step = float(cfg["timing"]["policy_step"])
        # leaders are searched (getLeader) as far as the expert needs to stop behind a standing
        # car from top speed with its hardest braking, and at least the perception radius
        v_top = max(float(cfg["road"]["speed_limit"]), float(cfg["expert"]["target_speed"]))
        b_max = -float(cfg["action"]["accel_range"][0])
        self.lookahead = max(float(cfg["observation"]["radius"]),
                             v_top ** 2 / (2 * b_max) + v_top * self.policy_step + 20.0)
        # routes and the like; inside the grid's output directory when there is one
        self._tmp = outputs.scratch_dir("sumo")
        # an env nobody closes still removes them: when it is collected, or at exit
        self._release_tmp = weakref.finalize(self, outputs.release_scratch, self._tmp)
        self._started = False
        self._closed = False
        self._lane_cache: dict[str, tuple[list[float], list[float], int, int]] = {}
        self.min_gap = float(cfg["expert"]["min_gap"])  # controlled vehicles use the expert vType
        self.observation_options = [o for o in OBSERVATION_OPTIONS if cfg["observation"].get(o)]
        self._renderer: Any = None
        self.demand: Demand | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        self._controlled: list[str] = []  # live controlled vehicles, in order of departure
        self._is_controlled: set[str] = set()
        self._records: dict[str, KinematicRecord] = {}  # last-known, for controlled vehicles
        self._lane_info: dict[str, tuple[str, float, int]] = {}  # lane id, heading, lane count
        self._results: dict[str, dict[int, Any]] = {}
        self._expert: Any = None  # envs.sumo.expert.SumoExpert, rebuilt per episode

    # --- episode ------------------------------------------------------------------------------

    def reset(self, seed: int) -> None:
        if self._closed:
            raise RuntimeError("this SumoBackend is closed")
        claim_libsumo(self)
        self.demand = generate(self.net, self.cfg, seed, self._tmp / "episode.rou.xml")
        args = sumo_args(self.net, self.demand, self.cfg, seed)
        if self._started and libsumo.simulation.isLoaded():
            libsumo.load(args)
        else:
            libsumo.start(["sumo", *args])
            self._started = True
        self._reset_state()
        self._is_controlled = set(self.demand.controlled)
        # SUMO reports the front bumper; positions are vehicle centres, half a length back
        self._half = {vid: 0.5 * self.demand.size_of(vid)[0] for vid in self.demand.vtype}
        libsumo.simulation.subscribe(list(SIM_VARS))
        # warm up in whole policy steps until a controlled vehicle is driving
        limit = self.demand.warmup + self.cfg["timing"]["horizon"] + 600.0
        while not self._controlled:
            self._advance()
            if libsumo.simulation.getTime() > limit:
                raise RuntimeError(f"{self.scenario.name}: no controlled vehicle departed within "
                                   f"{limit:.0f} s of simulated time")

    def controlled(self) -> list[str]:
        return list(self._controlled)

    def step(self, commands: dict[str, Command]) -> dict[str, str]:
        for vid, (accel, lateral) in commands.items():
            if vid not in self._records:
                continue
            libsumo.vehicle.setAcceleration(vid, float(accel), self.policy_step)
            if lateral:
                rec = self._records[vid]
                lane_id, _, n_lanes = self._lane_info[vid]
                target = rec["lane_index"] + (1 if lateral > 0 else -1)
                # impossible changes (no such lane, inside a junction) are ignored
                if not lane_id.startswith(":") and 0 <= target < n_lanes:
                    libsumo.vehicle.changeLane(vid, target, self.sim_step)
        return self._advance()

    def _advance(self) -> dict[str, str]:
        """One policy step of simulated time; returns ended controlled vehicles and reasons."""
        libsumo.simulationStep(libsumo.simulation.getTime() + self.policy_step)
        sim = libsumo.simulation.getSubscriptionResults()
        departed, arrived, colliding = (sim[v] for v in SIM_VARS)
        ended: dict[str, str] = {}
        collided = set(colliding)
        # with --collision.action remove a collided vehicle also leaves: collision wins
        for vid in self._controlled:
            if vid in collided:
                ended[vid] = "collision"
            elif vid in arrived:
                ended[vid] = "arrived"
        gone = set(arrived)
        for vid in departed:
            if vid in gone:
                continue  # departed and left within the same policy step
            if vid in self._is_controlled:
                libsumo.vehicle.subscribe(vid, list(CONTROLLED_VARS), parameters={
                    LEADER: self.lookahead})
                libsumo.vehicle.setSpeedMode(vid, UNSAFE_SPEED_MODE)
                libsumo.vehicle.setLaneChangeMode(vid, 0)
                self._controlled.append(vid)
            else:
                libsumo.vehicle.subscribe(vid, list(BACKGROUND_VARS))
        if ended:
            self._controlled = [v for v in self._controlled if v not in ended]
            for vid, reason in ended.items():
                self._records[vid]["collided"] = reason == "collision"
        self._results = libsumo.vehicle.getAllSubscriptionResults()
        self._update_records()
        return ended

    # --- state --------------------------------------------------------------------------------

    def _lane(self, lane_id: str) -> tuple[list[float], list[float], int, int]:
        """Cumulative shape lengths (in lane-position units), segment headings, lane count of
        the edge and lane index, from ``lane.getShape`` / ``getLength`` / ``edge.getLaneNumber``."""
        info = self._lane_cache.get(lane_id)
        if info is None:
            shape = np.asarray(libsumo.lane.getShape(lane_id), dtype=float)
            seg = np.diff(shape, axis=0)
            cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
            # lane positions are in lane lengths, which may differ from the drawn shape
            cum *= libsumo.lane.getLength(lane_id) / max(cum[-1], 1e-9)
            headings = np.arctan2(seg[:, 1], seg[:, 0])
            edge = libsumo.lane.getEdgeID(lane_id)
            n_lanes = 1 if lane_id.startswith(":") else libsumo.edge.getLaneNumber(edge)
            info = (cum[1:-1].tolist(), headings.tolist(), n_lanes,
                    int(lane_id.rsplit("_", 1)[1]))
            self._lane_cache[lane_id] = info
        return info

    def _update_records(self) -> None:
        """Records of live controlled vehicles from their subscriptions (``KinematicRecord``)."""
        res = self._results
        length, width = self.demand.size[EXPERT_TYPE]  # controlled vehicles are the expert's
        half = 0.5 * length
        min_gap = self.min_gap
        cos, sin = math.cos, math.sin
        for vid in self._controlled:
            r = res[vid]
            heading = (90.0 - r[ANGLE]) * DEG  # SUMO: compass degrees, clockwise from north
            fx, fy = r[POS]  # SUMO reports the front bumper; records use the vehicle centre
            leader = r[LEADER]
            lane_id = r[LANE_ID]
            cuts, headings, n_lanes, index = self._lane(lane_id)
            self._lane_info[vid] = (lane_id, headings[bisect_right(cuts, r[LANE_POS])], n_lanes)
            self._records[vid] = {
                "x": fx - half * cos(heading), "y": fy - half * sin(heading),
                "heading": heading, "speed": r[SPEED], "accel": r[ACCEL],
                "lane_index": index, "lane_offset": r[LANE_LAT],
                "length": length, "width": width,
                # getLeader's distance excludes the ego's minGap; records want bumper to bumper
                "leader_id": leader[0] if leader else "",
                "gap": leader[1] + min_gap if leader and leader[0] else math.inf,
                "collided": False, "off_road": False,
            }

    def snapshot(self, ended: tuple[str, ...] = ()) -> Snapshot:
        res = self._results
        ids = list(res)
        gone = [self._records[v] for v in ended]
        n = len(ids)
        # per-vehicle scalar math and one array: cheaper than numpy on a few dozen rows
        halves, default = self._half, 0.5 * VEHICLE_LENGTH
        cos, sin = math.cos, math.sin
        rows = []
        for vid, r in res.items():
            x, y = r[POS]
            h = (90.0 - r[ANGLE]) * DEG
            half = halves.get(vid, default)
            rows.append((x - half * cos(h), y - half * sin(h), h, r[SPEED]))
        state = np.array(rows, dtype=float).reshape(n, 4)
        xy, heading, speed = state[:, :2], state[:, 2], state[:, 3]
        if gone:
            xy = np.concatenate([xy, [(g["x"], g["y"]) for g in gone]])
            heading = np.concatenate([heading, [g["heading"] for g in gone]])
            speed = np.concatenate([speed, [g["speed"] for g in gone]])
        visible = np.zeros(len(xy), dtype=bool)
        visible[:n] = True
        records = {v: self._records[v] for v in (*self._controlled, *ended)}
        who = list(records)
        lane_heading, side_lanes = {}, {}
        for v in who:
            lane_id, lane_heading[v], n_lanes = self._lane_info[v]
            idx = records[v]["lane_index"]
            inside = lane_id[0] != ":"
            side_lanes[v] = (inside and idx + 1 < n_lanes, inside and idx > 0)
        snap = Snapshot(ids=ids + list(ended), xy=xy, heading=heading, speed=speed,
                        visible=visible, records=records, lane_heading=lane_heading,
                        side_lanes=side_lanes)
        if self.observation_options:  # opt-in blocks only when a scenario asks for them
            from roadmimic.envs.sumo.features import extras

            snap.extras = extras(self, self.observation_options)
        return snap

    # --- expert, rendering, closing -----------------------------------------------------------

    def expert_commands(self, ids: list[str]) -> dict[str, Command]:
        from roadmimic.envs.sumo.expert import expert_commands

        return expert_commands(self, ids)

    def expert_rules(self, ids: list[str]) -> dict[str, tuple[str, str]]:
        """The rules behind ``expert_commands`` (``envs.sumo.expert.RULES``)."""
        from roadmimic.envs.sumo.expert import expert_decisions

        return expert_decisions(self, ids)[1]

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from roadmimic.envs.sumo.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.net)
        return self._renderer.draw(self._results, set(self._controlled), self.demand)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._renderer is not None:
            self._renderer.close()
        if self._started and _active is self:
            libsumo.close()
        self._started = False
        release_libsumo(self)
        self._release_tmp()
