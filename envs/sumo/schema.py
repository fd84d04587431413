"""The SUMO backend's scenario fields and rules, and its own-network check (no libsumo needed).

A type-net road names a SUMO network file of the user's (``road.net_file``) and routes on it; the
file is read with ElementTree (expat: no external entities, bounded entity expansion) and its
sha256, not its place, is part of the scenario's hash.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from roadmimic.core import userinput
from roadmimic.core.userinput import Field, InputError, Validator
from roadmimic.envs.backends import PATH_RULE, PLAIN_PATH, PLAIN_RULE, PLAIN_TEXT, integer, number

NET_FIELDS = ("net_file", "routes")  # road fields of type net, left out of the hash when unset
MAX_NET_BYTES = 50_000_000
# [veh/h] all of a network's routes together: twice the most one road is given
# (traffic.flow <= 10,000). Past it SUMO spends the episode queueing insertions: 10^5 veh/h on
# a two-lane test network let no controlled vehicle depart, and 10^6 (100 routes of 10,000)
# ran 176 s before failing so.
MAX_TOTAL_FLOW = 20_000.0

FIELDS: dict[str, dict[str, Field]] = {
    "driver": {
        "sigma": number("SUMO driver imperfection (dawdling); 0 = deterministic", 0.0, 0, 1),
        "model": Field(str, "SUMO car-following model", "IDM", choices=("IDM", "Krauss")),
        "length": number("vehicle length [m] (SUMO vType length; default SUMO's 5 m car)", None,
                         2, 25),
        "width": number("vehicle width [m] (SUMO vType width; default 1.8 m)", None, 1, 3.5),
    },
    "road": {
        "ramp_length": number("on-ramp length [m]", 200.0, 50, 2000),
        "grid_size": integer("intersections per side", 3, 2, 6),
        "block_length": number("distance between intersections [m]", 150.0, 50, 1000),
        "signal_cycle": number("traffic-light cycle [s]", 60.0, 10, 240),
        "net_file": Field(str, "type net: your own SUMO network (.net.xml), relative to the "
                               "scenario file; its content is part of the hash", None,
                          max_length=500, pattern=PLAIN_PATH, rule=PATH_RULE),
        "routes": Field(dict, "type net: the routes vehicles drive, by name: {edges: [edge ids, "
                              "each connected to the next], flow: veh/h}", None,
                        max_items=100, keys=Field(str, "route name", max_length=200,
                                                  pattern=PLAIN_TEXT, rule=PLAIN_RULE),
                        values=Field(dict, "route", schema={
                            "edges": Field(list, "edge ids in driving order", required=True,
                                           items=Field(str, "edge id", max_length=200,
                                                       pattern=PLAIN_TEXT, rule=PLAIN_RULE),
                                           max_items=1000),
                            "flow": number("demand on this route [veh/h]", required=True, lo=0,
                                           hi=10_000)})),
    },
    "traffic": {
        "flow": number("main-road demand [veh/h]", 1800.0, 0, 10_000),
        "ramp_flow": number("on-ramp demand [veh/h]", 600.0, 0, 5000),
    },
    "controlled": {
        "fraction": number("probability a departing vehicle is controlled (sumo)", None, 0, 1),
    },
    "observation": {
        "signals": Field(bool, "opt-in: the next traffic light, red or yellow, and its distance",
                         False),
    },
}

ROAD_FIELDS = {"road.lanes": ("ring", "onramp", "grid"), "road.length": ("ring", "onramp"),
               "road.ramp_length": ("onramp",), "road.grid_size": ("grid",),
               "road.block_length": ("grid",), "road.signal_cycle": ("grid",),
               "road.net_file": ("net",), "road.routes": ("net",),
               "traffic.vehicles": ("ring",), "traffic.flow": ("onramp", "grid"),
               "traffic.ramp_flow": ("onramp",)}


def check(cfg: dict[str, Any], v: Validator, prefix: str) -> None:
    """The own-network fields go with road type net, and only with it."""
    at = f"{prefix}.road" if prefix else "road"
    net = cfg["road"]["type"] == "net"
    for key in NET_FIELDS:
        if net != (cfg["road"][key] is not None):
            v.problem(f"{at}.{key}", "required with road.type net" if net
                      else "only for road.type net (your own network)")
    if net and cfg["road"]["routes"]:
        total = sum(float(r["flow"]) for r in cfg["road"]["routes"].values())
        if not total <= MAX_TOTAL_FLOW:
            v.problem(f"{at}.routes", f"{total:g} veh/h on all routes together, more than "
                                      f"{MAX_TOTAL_FLOW:g}")


def resolve(cfg: dict[str, Any], v: Validator, prefix: str, root: Path,
            checked: dict[str, Any]) -> None:
    """A type-net road's file (a SUMO network: its edges and connections) and routes that drive
    on it; records the file's absolute path and sha256 in the resolved road. ``checked`` keeps
    what earlier splits found, so a problem a split inherits is reported once."""
    if cfg["road"]["type"] != "net":
        return
    road = cfg["road"]
    at = f"{prefix}.road" if prefix else "road"
    key = json.dumps([road["net_file"], road["routes"]], sort_keys=True)
    if key in checked:
        if checked[key] is not None:
            road["net_path"], road["net_sha256"] = checked[key]
        return
    checked[key] = None
    try:
        path = (Path(root) / road["net_file"]).resolve()
    except (OSError, RuntimeError) as exc:  # a symlink loop, a name too long
        v.problem(f"{at}.net_file", f"{road['net_file']}: cannot be resolved ({exc})")
        return
    file_key = f"file:{path}"
    seen = file_key in checked
    problem = checked[file_key] = checked[file_key] if seen else _net_problem(path)
    if isinstance(problem, str):
        if not seen:
            v.problem(f"{at}.net_file", f"{road['net_file']}: {problem}")
        return
    edges, connections, digest = problem
    ok = True
    for name, route in road["routes"].items():
        where = f"{at}.routes.{name}.edges"
        unknown = [e for e in route["edges"] if e not in edges]
        if not route["edges"] or unknown:
            v.problem(where, f"edge {unknown[0]!r} is not in {road['net_file']}" if unknown
                      else "needs at least one edge")
            ok = False
            continue
        for a, b in zip(route["edges"], route["edges"][1:]):
            if (a, b) not in connections:
                v.problem(where, f"edge {a!r} does not connect to {b!r} in {road['net_file']}")
                ok = False
                break
    if ok:
        checked[key] = road["net_path"], road["net_sha256"] = str(path), digest


def _net_problem(path: Path) -> str | tuple[set[str], set[tuple[str, str]], str]:
    """What is wrong with SUMO network file ``path``, or its normal edges, connections and
    sha256."""
    # what SUMO will be handed is checked as SUMO will get it: depth, size, DTD, numbers
    from roadmimic.envs.sumo.network import check_net

    if not path.exists():
        return "no such file"
    try:
        data = userinput.read_bytes(path, max_bytes=MAX_NET_BYTES)
        root = check_net(data, path)
    except InputError as exc:
        return exc.entries[0].what
    edges = {e.get("id") for e in root.iter("edge") if e.get("function") in (None, "normal")}
    if not edges:
        return "has no edges"
    connections = {(c.get("from"), c.get("to")) for c in root.iter("connection")}
    return edges, connections, hashlib.sha256(data).hexdigest()
