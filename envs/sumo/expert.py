"""The SUMO expert: SUMO's own car-following model, held safely for a policy step, plus MOBIL.

Acceleration. The desired next-step speed is the minimum of (all hypothetical-state queries, none of
which change the simulation):
- ``vehicle.getFollowSpeed(id, v, gap, vLeader, bLeader, leaderID)`` - the controlled vType's model
  (IDM or Krauss) behind the leader from ``getLeader``, or with a free road when there is none;
- ``v + accel * dt``, ``vehicle.getAllowedSpeed`` and ``getMaxSpeed`` - acceleration bound, speed
  limit and desired speed;
- ``vehicle.getStopSpeed(id, v, dist)`` before a red light (``getNextTLS``; yellow only when it can
  stop comfortably) and before the end of a lane that does not continue (``getBestLanes``).
That speed, turned into an acceleration ``(v_next - v) / sim_step``, is quantised to the action bins
*here*: the nearest bin if holding it for the whole policy step stays safe, else the next lower safe
bin. "Safe" is kinematic: with SUMO's ``setAcceleration`` ramp (speed never below 0), the gap to a
leader braking at its ``decel`` stays non-negative at every SUMO step and the ego can still stop
behind it (or before the stop line) with the strongest braking bin. The command carries the
unquantised acceleration (clipped to the action range) when its nearest bin is the safe one, so
``ActionCodec.encode`` gives that bin and metrics measure errors against what the model wanted;
otherwise the safe bin's value.

Lane change (MOBIL, Kesting, Treiber & Helbing 2007). For each side lane: new leader and follower
from ``vehicle.getNeighbors``; their accelerations before and after from ``getFollowSpeed`` of each
vehicle's own model; change if the new follower need not brake harder than its ``decel``, nobody
overlaps, and ``a_ego' - a_ego + p (a_new' - a_new + a_old' - a_old) > a_th``. Strategic changes
come first: when ``getBestLanes`` says the current lane does not continue (the on-ramp's
acceleration lane), change toward ``bestLaneOffset`` whenever it is safe; discretionary changes into
such a lane are never made.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import libsumo
import numpy as np

from roadmimic.envs.actions import Command
from roadmimic.envs.sumo.demand import EXPERT_TYPE

if TYPE_CHECKING:
    from roadmimic.envs.sumo.backend import SumoBackend

FREE_GAP = 1e4  # [m] "no leader" for getFollowSpeed
STOP_MARGIN = 1.0  # [m] stop this far before a stop line or lane end
LEFT, RIGHT = 1, -1
LCA_LEFT, LCA_RIGHT = 1 << 1, 1 << 2  # SUMO LaneChangeAction bits (traci.constants.LCA_*)


class SumoExpert:
    """Expert commands for the controlled vehicles of one ``SumoBackend``."""

    def __init__(self, backend: SumoBackend):
        self.b = backend
        cfg = backend.cfg
        self.params = cfg["expert"]
        lo, hi = cfg["action"]["accel_range"]
        self.bins = np.linspace(lo, hi, int(cfg["action"]["accel_bins"]))
        self.b_max = -float(lo)  # strongest braking the expert can command
        self.dt = backend.sim_step
        self.horizon = backend.policy_step
        n = int(round(self.horizon / self.dt))
        self.t = self.dt * np.arange(1, n + 1)  # SUMO step times within a policy step
        self._decel: dict[str, float] = {}
        self.length = backend.demand.size[EXPERT_TYPE][0]  # the controlled vehicles' own

    # --- queries ------------------------------------------------------------------------------

    def speed(self, vid: str) -> float:
        return float(self.b._results[vid][libsumo.VAR_SPEED])

    def decel(self, vid: str) -> float:
        d = self._decel.get(vid)
        if d is None:
            d = self._decel[vid] = float(libsumo.vehicle.getDecel(vid))
        return d

    def follow_accel(self, vid: str, v: float, leader: str, gap: float) -> float:
        """Acceleration of ``vid``'s own SUMO model at speed ``v`` behind ``leader`` (gap net of
        ``vid``'s minGap), or on a free road when ``leader`` is empty."""
        if leader:
            vn = libsumo.vehicle.getFollowSpeed(vid, v, gap, self.speed(leader),
                                                self.decel(leader), leader)
        else:
            vn = libsumo.vehicle.getFollowSpeed(vid, v, FREE_GAP, v, self.decel(vid), "")
        # Krauss's follow speed is only the safe speed: bound it by acceleration, the lane's
        # allowed speed and the driver's own desired speed (vType maxSpeed)
        vn = min(vn, v + float(libsumo.vehicle.getAccel(vid)) * self.dt,
                 libsumo.vehicle.getAllowedSpeed(vid), libsumo.vehicle.getMaxSpeed(vid))
        return (max(vn, 0.0) - v) / self.dt

    # --- acceleration -------------------------------------------------------------------------

    def _profile(self, v: float, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Travel and speed at each SUMO step for each candidate ``a`` (rows) under SUMO's
        ``setAcceleration`` ramp: linear from ``v``, reaching 0 at the end at the lowest."""
        a_eff = np.maximum(a, -v / self.horizon)[:, None]
        return v * self.t + 0.5 * a_eff * self.t ** 2, v + a_eff * self.t

    def _safe_leader(self, v: float, a: np.ndarray, gap: float, vl: float,
                     bl: float) -> np.ndarray:
        x, vt = self._profile(v, a)
        bl = max(bl, 0.1)
        tl = np.minimum(self.t, vl / bl)
        xl = vl * tl - 0.5 * bl * tl ** 2
        vlt = vl - bl * tl
        g = gap + xl[None, :] - x
        floor = min(gap, 0.0) - 1e-6  # already too close: at least do not close in further
        ok = (g >= floor).all(axis=1)
        stop = g[:, -1] + vlt[-1] ** 2 / (2 * bl) - vt[:, -1] ** 2 / (2 * self.b_max)
        return ok & (stop >= floor)

    def _safe_stop(self, v: float, a: np.ndarray, dist: float) -> np.ndarray:
        x, vt = self._profile(v, a)
        room = dist - x[:, -1] - vt[:, -1] ** 2 / (2 * self.b_max)
        return (x[:, -1] <= max(dist, 0.0) + 1e-6) & (room >= min(dist, 0.0) - 1e-6)

    def _stops(self, vid: str, v: float) -> list[tuple[float, str]]:
        """Distances to points the vehicle must stop before, with their rule: red (or stoppable
        yellow) lights and the end of a lane that does not continue along the route."""
        stops = []
        tls = libsumo.vehicle.getNextTLS(vid)
        if tls:
            _, _, dist, state = tls[0]
            comfortable = v * v / (2 * float(self.params["decel_comfort"]))
            if state and (state in "rRu" or (state in "yY" and dist >= comfortable)):
                stops.append((dist - STOP_MARGIN, "traffic_light"))
        lane_id = self.b._lane_info[vid][0]
        if not lane_id.startswith(":"):
            best = libsumo.vehicle.getBestLanes(vid)
            longest = max(b[1] for b in best)
            for lane, length, _, offset, *_ in best:
                if lane == lane_id and offset != 0 and length < longest:
                    pos = libsumo.vehicle.getLanePosition(vid)
                    stops.append((length - pos - STOP_MARGIN, "lane_end"))
        return stops

    def accel(self, vid: str, leaders: list[tuple[str, float]]) -> float:
        """The acceleration whose bin is safe behind every leader in ``leaders`` (gap net of
        minGap) and before every stop point, when held for the whole policy step: the desired
        one if its nearest bin is safe, else the next lower safe bin's value."""
        return self._accel(vid, [(lid, gap, "") for lid, gap in leaders])[0]

    def _accel(self, vid: str, leaders: list[tuple[str, float, str]]) -> tuple[float, str]:
        """``accel`` with each leader's rule name; returns the rule that set it (``RULES``)."""
        v = self.speed(vid)
        desired = [(self.follow_accel(vid, v, lid, gap), rule or "follow")
                   for lid, gap, rule in leaders] or [
            (self.follow_accel(vid, v, "", FREE_GAP), "free")]
        stops = self._stops(vid, v)
        for dist, rule in stops:
            desired.append(((max(libsumo.vehicle.getStopSpeed(vid, v, max(dist, 0.0)), 0.0) - v)
                            / self.dt, rule))
        a_des, rule = min(desired, key=lambda d: d[0])
        ok = np.ones(len(self.bins), dtype=bool)
        for lid, gap, _ in leaders:
            if lid:
                ok &= self._safe_leader(v, self.bins, gap, self.speed(lid), self.decel(lid))
        for dist, _ in stops:
            ok &= self._safe_stop(v, self.bins, dist)
        nearest = int(np.argmin(np.abs(self.bins - a_des)))
        if ok[nearest]:  # encode() picks the same nearest bin
            return float(np.clip(a_des, self.bins[0], self.bins[-1])), rule
        for i in range(nearest - 1, -1, -1):
            if ok[i]:
                return float(self.bins[i]), "safe_bin"
        return float(self.bins[0]), "safe_bin"

    # --- lane change --------------------------------------------------------------------------

    def _neighbour(self, vid: str, side: int, leaders: bool) -> tuple[str, float]:
        mode = (1 if side == RIGHT else 0) | (2 if leaders else 0)  # getNeighbors bit layout
        found = libsumo.vehicle.getNeighbors(vid, mode)
        if not found:
            return "", math.inf
        return min(found, key=lambda n: n[1])

    def _follower_accel(self, fid: str, leader: str, gap: float) -> float:
        return self.follow_accel(fid, self.speed(fid), leader, gap) if fid else 0.0

    def conflict_distance(self, vid: str) -> float:
        """Closer than this along the lane, two vehicles must not enter one lane together."""
        return 2 * self.length + 2 * float(self.params["min_gap"]) + self.speed(vid) * (
            self.horizon + 1.0)

    def _contested(self, vid: str, edge: str, beyond: int, towards: int, n_lanes: int) -> bool:
        """Whether a background vehicle in the lane beyond the target, close alongside, wants to
        change into the target lane too (its saved ``getLaneChangeState`` toward it). Controlled
        vehicles are arbitrated in ``expert_commands``."""
        if not 0 <= beyond < n_lanes:
            return False
        pos = self.b._results[vid][libsumo.VAR_LANEPOSITION]
        reach = self.conflict_distance(vid)
        bit = LCA_LEFT if towards == LEFT else LCA_RIGHT
        for other in libsumo.lane.getLastStepVehicleIDs(f"{edge}_{beyond}"):
            if other in self.b._is_controlled:
                continue
            if abs(libsumo.vehicle.getLanePosition(other) - pos) < reach and (
                    libsumo.vehicle.getLaneChangeState(other, towards)[0] & bit):
                return True
        return False

    def lane_change(self, vid: str) -> tuple[int, tuple[str, float] | None]:
        """+1 / 0 / -1 and, for a change, the new leader (id, net gap) to stay safe behind."""
        rec = self.b._records[vid]
        lane_id, _, n_lanes = self.b._lane_info[vid]
        if lane_id.startswith(":") or n_lanes < 2:
            return 0, None
        idx = rec["lane_index"]
        best = {b[0]: b for b in libsumo.vehicle.getBestLanes(vid)}
        edge = lane_id.rsplit("_", 1)[0]
        offset = best[lane_id][3] if lane_id in best else 0
        v = self.speed(vid)
        lead = rec["leader_id"]
        lead_gap = rec["gap"] - float(self.params["min_gap"]) if lead else FREE_GAP
        a_now = self.follow_accel(vid, v, lead, lead_gap)
        follower, f_gap = libsumo.vehicle.getFollower(vid, self.b.lookahead)
        p = float(self.params["politeness"])
        choice, best_gain, new_leader = 0, float(self.params["lane_change_threshold"]), None
        for side in (LEFT, RIGHT):
            target = idx + side
            if not 0 <= target < n_lanes:
                continue
            tgt = best.get(f"{edge}_{target}")
            if tgt is None or (offset == 0 and tgt[3] != 0):
                continue  # never drift into a lane that leaves the route
            nl, nl_gap = self._neighbour(vid, side, leaders=True)
            nf, nf_gap = self._neighbour(vid, side, leaders=False)
            if nl_gap < 0 or nf_gap < 0:
                continue  # someone alongside
            nl_gap = nl_gap if nl else FREE_GAP
            a_ego = self.follow_accel(vid, v, nl, nl_gap)
            gain = a_ego - a_now
            if nf:
                nf_lead, nf_lead_gap = (libsumo.vehicle.getLeader(nf, self.b.lookahead)
                                        or ("", FREE_GAP))
                a_nf_before = self._follower_accel(nf, nf_lead, nf_lead_gap if nf_lead
                                                   else FREE_GAP)
                a_nf_after = self._follower_accel(nf, vid, nf_gap)
                if a_nf_after < -self.decel(nf) or not self._safe_leader(
                        self.speed(nf), np.array([a_nf_after]), nf_gap, v, self.b_max)[0]:
                    continue  # the new follower would have to brake too hard
                gain += p * (a_nf_after - a_nf_before)
            if follower:
                a_of_before = self._follower_accel(follower, vid, f_gap)
                of_gap = (f_gap + self.length + float(self.params["min_gap"]) + lead_gap
                          if lead else FREE_GAP)
                a_of_after = self._follower_accel(follower, lead, of_gap)
                gain += p * (a_of_after - a_of_before)
            if a_ego < -float(self.params["decel_comfort"]):
                continue
            if self._contested(vid, edge, target + side, -side, n_lanes):
                continue
            if offset != 0 and np.sign(offset) == side:
                return side, (nl, nl_gap)  # strategic: leave a lane that ends, whenever safe
            if offset == 0 and gain > best_gain:
                choice, best_gain, new_leader = side, gain, (nl, nl_gap)
        return choice, new_leader

    def command(self, vid: str) -> Command:
        return self.decision(vid)[0]

    def decision(self, vid: str) -> tuple[Command, tuple[str, str]]:
        """The command and the rules that made it: (acceleration rule, lateral rule) of
        ``RULES``."""
        rec = self.b._records[vid]
        lead = rec["leader_id"]
        leaders = [(lead, rec["gap"] - float(self.params["min_gap"]), "follow")] if lead else []
        side, new_leader = self.lane_change(vid)
        if new_leader is not None and new_leader[0]:
            # safe in both lanes while the change happens
            leaders.append((*new_leader, "target_lane_leader"))
        accel, rule = self._accel(vid, leaders)
        lateral = "keep" if side == 0 else ("strategic" if self._leaving(vid) else "mobil")
        return (accel, float(side)), (rule, lateral)

    def _leaving(self, vid: str) -> bool:
        """Whether the vehicle's lane does not continue along its route (``getBestLanes``)."""
        lane_id = self.b._lane_info[vid][0]
        best = {b[0]: b for b in libsumo.vehicle.getBestLanes(vid)}
        return lane_id in best and best[lane_id][3] != 0


RULES = {
    "acceleration": ("free", "follow", "target_lane_leader", "traffic_light", "lane_end",
                     "safe_bin"),
    "lateral": ("keep", "mobil", "strategic", "arbitrated"),
}
"""The rules ``SumoExpert.decision`` names: for the acceleration, the smallest desired term (the
vType's model on a free road, behind the leader, behind the target lane's leader during a change,
``getStopSpeed`` before a light or a lane end), or ``safe_bin`` when the nearest bin was unsafe
and a lower one was taken; for the lane, a MOBIL change, a strategic change off a lane that ends,
or a change withdrawn because another controlled vehicle claimed the lane (``arbitrated``)."""


def expert_commands(backend: SumoBackend, ids: list[str]) -> dict[str, Command]:
    """``Backend.expert_commands`` for SUMO: queries only, the simulation is left unchanged."""
    return expert_decisions(backend, ids)[0]


def expert_decisions(backend: SumoBackend, ids: list[str]
                     ) -> tuple[dict[str, Command], dict[str, tuple[str, str]]]:
    """``expert_commands`` and the rules of each (``RULES``)."""
    expert = getattr(backend, "_expert", None)
    if expert is None or expert.b is not backend:
        expert = backend._expert = SumoExpert(backend)
    decided = {vid: expert.decision(vid) for vid in ids}
    commands = {vid: d[0] for vid, d in decided.items()}
    rules = {vid: d[1] for vid, d in decided.items()}
    # Arbitrate controlled vehicles that would enter one lane side by side in the same step:
    # the one further ahead goes, the other keeps its lane (its acceleration is already safe
    # for both lanes).
    claims: dict[str, list[tuple[float, float]]] = {}
    changers = [v for v in ids if commands[v][1] != 0]
    pos = {v: backend._results[v][libsumo.VAR_LANEPOSITION] for v in changers}
    for vid in sorted(changers, key=lambda v: (-pos[v], v)):
        lane_id = backend._lane_info[vid][0]
        edge = lane_id.rsplit("_", 1)[0]
        target = f"{edge}_{backend._records[vid]['lane_index'] + int(commands[vid][1])}"
        reach = expert.conflict_distance(vid)
        if any(abs(p - pos[vid]) < max(reach, r) for p, r in claims.get(target, [])):
            commands[vid] = (commands[vid][0], 0.0)
            rules[vid] = (rules[vid][0], "arbitrated")
        else:
            claims.setdefault(target, []).append((pos[vid], reach))
    return commands, rules
