"""Per-episode demand: vehicle types and vehicles drawn from the reset seed, as a route file.

Every random choice (departure times, lanes, driver types, trips, which vehicles are controlled)
comes from ``numpy.random.default_rng(seed)``, and SUMO itself runs with ``--seed seed``, so one
seed gives one episode. Controlled vehicles have ids ``c.<k>`` and the ``expert`` vType;
background vehicles ``b.<k>`` and one vType per ``traffic.drivers`` entry (drawn per vehicle with
the given shares).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from roadmimic.envs.sumo.network import Network

CONTROLLED_PREFIX = "c."
EXPERT_TYPE = "expert"
VEHICLE_LENGTH = 5.0  # [m] SUMO's passenger default, stated explicitly so records can use it
VEHICLE_WIDTH = 1.8


@dataclass
class Demand:
    route_file: Path
    warmup: float  # [s] background-only fill time before controlled vehicles depart
    controlled: list[str]  # in planned departure order
    min_gap: dict[str, float] = field(default_factory=dict)  # by vType id
    size: dict[str, tuple[float, float]] = field(default_factory=dict)  # (length, width) by vType
    vtype: dict[str, str] = field(default_factory=dict)  # by vehicle id

    def size_of(self, vid: str) -> tuple[float, float]:
        """(length, width) of vehicle ``vid``: its vType's."""
        return self.size[self.vtype[vid]] if vid in self.vtype else vehicle_size({})


def vehicle_size(params: dict[str, Any]) -> tuple[float, float]:
    """(length, width) of a driver type: its own, else SUMO's passenger car."""
    return (float(params.get("length") or VEHICLE_LENGTH),
            float(params.get("width") or VEHICLE_WIDTH))


def vtype_xml(type_id: str, params: dict[str, Any]) -> str:
    """A ``<vType>`` from roadmimic driver parameters (``envs.scenario.DRIVER``)."""
    length, width = vehicle_size(params)
    attrs = {
        "id": type_id, "length": length, "width": width,
        "carFollowModel": params["model"], "maxSpeed": params["target_speed"],
        "tau": params["time_gap"], "minGap": params["min_gap"], "accel": params["accel_max"],
        "decel": params["decel_comfort"], "sigma": params["sigma"],
        # desired speed = maxSpeed, not a random factor of the lane speed
        "speedFactor": 1.0, "speedDev": 0.0, "sigmaStep": 1.0,
    }
    if params["model"] == "IDM":
        attrs["delta"] = params["delta"]
    return "<vType " + " ".join(f"{k}={quoteattr(str(v))}" for k, v in attrs.items()) + "/>"


def warmup_time(road: dict[str, Any], net: Network) -> float:
    """Background-only fill time so controlled vehicles meet traffic; 0 on the closed ring."""
    if road["type"] == "ring":
        return 0.0
    if road["type"] == "net":  # half the longest route
        lengths = net.meta["edge_lengths"]
        extent = 0.5 * max(sum(lengths[e] for e in edges)
                           for edges in net.meta["routes"].values())
    elif road["type"] == "onramp":
        extent = 0.6 * road["length"]
    else:
        extent = 0.5 * (road["grid_size"] + 1) * road["block_length"]
    return float(min(60.0, round(extent / road["speed_limit"])))


def generate(net: Network, cfg: dict[str, Any], seed: int, out: Path) -> Demand:
    """Write ``out`` (a route file) for one episode of ``cfg`` and describe it."""
    rng = np.random.default_rng(seed)
    road, traffic, ctl = cfg["road"], cfg["traffic"], cfg["controlled"]
    drivers = traffic["drivers"]
    shares = np.array([d["share"] for d in drivers], dtype=float)
    shares /= shares.sum()
    types = [vtype_xml(EXPERT_TYPE, cfg["expert"])]
    types += [vtype_xml(f"bg_{d['name']}", d["params"]) for d in drivers]
    demand = Demand(route_file=out, warmup=warmup_time(road, net), controlled=[])
    demand.min_gap[EXPERT_TYPE] = float(cfg["expert"]["min_gap"])
    demand.size[EXPERT_TYPE] = vehicle_size(cfg["expert"])
    for d in drivers:
        demand.min_gap[f"bg_{d['name']}"] = float(d["params"]["min_gap"])
        demand.size[f"bg_{d['name']}"] = vehicle_size(d["params"])
    longest = max(length for length, _ in demand.size.values())
    end = demand.warmup + cfg["timing"]["horizon"] + 10.0

    def bg_type() -> str:
        return f"bg_{drivers[int(rng.choice(len(drivers), p=shares))]['name']}"

    chooser = _Chooser(ctl, rng, demand)
    routes: list[str] = []
    vehicles: list[tuple[float, str]] = []
    if road["type"] == "ring":
        # the route repeats around the ring for longer than the episode can last (a literal
        # "forever" would make SUMO expand and scan a huge route)
        laps = int(math.ceil(end * road["speed_limit"] / road["length"])) + 2
        for name, edges in net.meta["routes"].items():
            routes.append(f'<route id="r_{name}" edges="{" ".join(edges)}" repeat="{laps}"/>')
        # front bumpers are placed on [length, edge end] of each half, so no car straddles a
        # junction at insertion; positions are spread evenly over that usable length
        usable = {e: net.meta["edge_lengths"][e] - longest - 0.5 for e in ("top", "bottom")}
        total_len = usable["top"] + usable["bottom"]
        n_ctl = int(ctl["count"] or max(1, round(ctl["fraction"] * traffic["vehicles"])))
        n_ctl = min(n_ctl, ctl["max_agents"])
        total = traffic["vehicles"] + n_ctl
        spacing = total_len / total
        start = rng.uniform(0, total_len)
        offset = int(rng.integers(total))
        chosen = {(offset + round(i * total / n_ctl)) % total for i in range(n_ctl)}
        # jitter the even spacing, but never below a car length plus the largest minGap (SUMO
        # would refuse to insert such a car at t = 0)
        needed = longest + max(demand.min_gap.values()) + 0.5
        jitter = max(0.0, min(0.1 * spacing, 0.5 * (spacing - needed)))
        for i in range(total):
            pos = (start + i * spacing + rng.uniform(-jitter, jitter)) % total_len
            edge = "top" if pos < usable["top"] else "bottom"
            pos = longest + (pos if edge == "top" else pos - usable["top"])
            lane = int(rng.integers(road["lanes"]))
            if i in chosen:
                vid, vtype = chooser.controlled_id(), EXPERT_TYPE
            else:
                vid, vtype = chooser.background_id(), bg_type()
            demand.vtype[vid] = vtype
            vehicles.append((0.0, f'<vehicle id="{vid}" type="{vtype}" route="r_{edge}" '
                                  f'depart="0" departPos="{pos:.2f}" departLane="{lane}" '
                                  'departSpeed="0"/>'))
    elif road["type"] in ("onramp", "net"):
        for name, edges in net.meta["routes"].items():
            routes.append(f'<route id={quoteattr("r_" + name)} '
                          f'edges={quoteattr(" ".join(edges))}/>')
        if road["type"] == "onramp":
            arrivals = [(t, "main") for t in _poisson(rng, traffic["flow"], end)]
            arrivals += [(t, "ramp") for t in _poisson(rng, traffic["ramp_flow"], end)]
        else:  # one Poisson stream per route, in the routes' order
            arrivals = [(t, name) for name, r in road["routes"].items()
                        for t in _poisson(rng, r["flow"], end)]
        for t, route in sorted(arrivals):
            if road["type"] == "net":
                lane = "best"
            else:
                lane = str(int(rng.integers(net.meta["main_lanes"]))) if route == "main" else "0"
            vid, vtype = chooser.draw(t, bg_type)
            demand.vtype[vid] = vtype
            vehicles.append((t, f'<vehicle id="{vid}" type="{vtype}" '
                                f'route={quoteattr("r_" + route)} depart="{t:.2f}" '
                                f'departLane="{lane}" departSpeed="max"/>'))
    else:
        entries, exits = net.meta["entries"], net.meta["exits"]
        for t in _poisson(rng, traffic["flow"], end):
            i = int(rng.integers(len(entries)))
            # any exit but straight back out where the vehicle came in (no U-turns)
            j = int(rng.choice([k for k in range(len(exits)) if k != i]))
            vid, vtype = chooser.draw(t, bg_type)
            demand.vtype[vid] = vtype
            vehicles.append((t, f'<trip id="{vid}" type="{vtype}" from="{entries[i]}" '
                                f'to="{exits[j]}" depart="{t:.2f}" departLane="best" '
                                'departSpeed="max"/>'))
    body = "\n".join(types + routes + [v for _, v in sorted(vehicles, key=lambda x: x[0])])
    out.write_text(f"<routes>\n{body}\n</routes>\n")
    return demand


def _poisson(rng: np.random.Generator, per_hour: float, end: float) -> list[float]:
    """Departure times of a Poisson process of ``per_hour`` vehicles per hour on [0, end)."""
    if per_hour <= 0:
        return []
    n = int(rng.poisson(per_hour * end / 3600.0))
    # rounded to the 0.01 s printed in the route file, so sorting matches SUMO's order
    return sorted(float(round(t, 2)) for t in rng.uniform(0.0, end, n))


class _Chooser:
    """Decides which departing vehicles are controlled: ``count`` -> the first N departing after
    warm-up; ``fraction`` -> each with that probability (the first one always, so an episode has an
    agent), at most ``max_agents`` per episode."""

    def __init__(self, ctl: dict[str, Any], rng: np.random.Generator, demand: Demand):
        self.ctl, self.rng, self.demand = ctl, rng, demand
        self.n_bg = 0

    def controlled_id(self) -> str:
        vid = f"{CONTROLLED_PREFIX}{len(self.demand.controlled)}"
        self.demand.controlled.append(vid)
        return vid

    def background_id(self) -> str:
        self.n_bg += 1
        return f"b.{self.n_bg - 1}"

    def draw(self, t: float, bg_type: Any) -> tuple[str, str]:
        u = self.rng.uniform()  # drawn for every vehicle so the stream does not depend on the cap
        n = len(self.demand.controlled)
        if t >= self.demand.warmup and n < self.ctl["max_agents"]:
            if self.ctl["count"] is not None:
                take = n < self.ctl["count"]
            else:
                take = n == 0 or u < self.ctl["fraction"]
            if take:
                return self.controlled_id(), EXPERT_TYPE
        return self.background_id(), bg_type()

