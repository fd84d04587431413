"""Scenario files: a strict schema, splits, content hash.

A scenario is one YAML document under ``envs/scenarios/``, read by the strict reader of
``core.userinput``. ``load_scenario`` validates it against ``SCHEMA`` and resolves every split
(``train`` plus shift splits that override parts of the base) into a plain nested ``dict``; the
backends read only those resolved dicts. Every problem is reported as a ``ScenarioError`` naming
the file, the field path (``traffic.density``) and the line. The format:
docs/architecture.md#scenario-files.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from roadmimic.core.userinput import (
    Field,
    InputError,
    Problem,
    Validator,
    name_field,
    parse_yaml,
    read_text,
    type_name,
)

SCENARIO_DIR = Path(__file__).parent / "scenarios"
BACKENDS = ("highway", "sumo")
ACTION_MODES = ("accel_lane", "accel_steer")
MAX_STEER_HOLD = 0.5  # [s] longest accel_steer policy step: envs.highway.expert.held_steering
ENGINES = ("fast", "stock")  # highway-env engines (envs.highway.fast), identical results


class ScenarioError(InputError):
    """Problems in a scenario file, each one line ``file:line: path: what``."""


def _num(doc: str, default: float | None = None, lo: float | None = None,
         hi: float | None = None, **kw: Any) -> Field:
    return Field((int, float), doc, default=default, min=lo, max=hi, **kw)


def _int(doc: str, default: int | None = None, lo: int | None = None,
         hi: int | None = None, **kw: Any) -> Field:
    return Field(int, doc, default=default, min=lo, max=hi, **kw)


def _backends(spec: Field) -> tuple[str, ...]:
    """The backends that accept a field (``Field.only``; ``None`` = all)."""
    return spec.only or BACKENDS


# Driver parameters shared by the expert and the background driver types. highway-env maps them onto
# IDMVehicle's class constants (per vehicle); SUMO onto vType attributes.
DRIVER = {
    "target_speed": _num("desired speed [m/s] (SUMO: vType maxSpeed)", 25.0, 1, 60),
    "time_gap": _num("desired time headway [s] (IDM T; SUMO tau)", 1.5, 0.1, 5),
    "min_gap": _num("standstill gap [m] (IDM s0; SUMO minGap)", 5.0, 0.5, 20),
    "accel_max": _num("maximum acceleration [m/s^2] (IDM a; SUMO accel)", 3.0, 0.1, 10),
    "decel_comfort": _num("comfortable deceleration [m/s^2] (IDM b; SUMO decel)", 5.0, 0.1, 10),
    "delta": _num("IDM acceleration exponent", 4.0, 1, 8),
    "politeness": _num("MOBIL politeness p", 0.1, 0, 1),
    "lane_change_threshold": _num("MOBIL threshold a_th [m/s^2]", 0.2, 0, 3),
    "sigma": _num("SUMO driver imperfection (dawdling); 0 = deterministic", 0.0, 0, 1,
                  only=("sumo",)),
    "model": Field(str, "SUMO car-following model", "IDM", choices=("IDM", "Krauss"),
                   only=("sumo",)),
    "length": _num("vehicle length [m] (SUMO vType length; default SUMO's 5 m car)", None, 2,
                   25, only=("sumo",)),
    "width": _num("vehicle width [m] (SUMO vType width; default 1.8 m)", None, 1, 3.5,
                  only=("sumo",)),
}
VEHICLE_SIZE = ("length", "width")  # left out of the hash when unset (see _hashed)

DRIVER_TYPE = {
    "name": Field(str, "driver type name", required=True),
    "share": _num("fraction of background vehicles of this type", required=True, lo=0, hi=1),
    "params": Field(dict, "driver parameters (as for expert)", schema=DRIVER, default={}),
}

EGO_FEATURES = ("speed", "accel", "heading", "lane_offset", "left_lane", "right_lane")
NEIGHBOUR_FEATURES = ("present", "dx", "dy", "dvx", "dvy", "heading")
# Opt-in observation blocks (envs.observation), appended after the neighbours when switched on;
# off, the observation and the scenario hash are what they were without them.
OBSERVATION_OPTIONS = ("lane_neighbours", "lane_end", "route", "signals", "junction",
                       "target_lane")

SCHEMA: dict[str, Field] = {
    "name": name_field("scenario id", required=True),
    "version": _int("behaviour version; bump when the simulation changes", 1, 1),
    "description": Field(str, "one-line summary", ""),
    "backend": Field(str, "simulator", required=True, choices=BACKENDS),
    "engine": Field(str, "highway-env engine: fast (identical trajectories, faster) or stock "
                         "(plain highway-env code paths); not part of the content hash",
                    "fast", choices=ENGINES, only=("highway",)),
    "road": Field(dict, "road or network", required=True, schema={
        "type": Field(str, "highway: highway, merge, roundabout, intersection; "
                           "sumo: ring, onramp, grid, net (your own network)", required=True),
        "lanes": _int("lanes per direction", 2, 1, 6),
        "length": _num("road length / ring circumference [m]", None, 50, 20_000),
        "speed_limit": _num("speed limit [m/s]", 30.0, 5, 60),
        "ramp_length": _num("on-ramp length [m]", 200.0, 50, 2000, only=("sumo",)),
        "grid_size": _int("intersections per side", 3, 2, 6, only=("sumo",)),
        "block_length": _num("distance between intersections [m]", 150.0, 50, 1000,
                             only=("sumo",)),
        "signal_cycle": _num("traffic-light cycle [s]", 60.0, 10, 240, only=("sumo",)),
        "net_file": Field(str, "type net: your own SUMO network (.net.xml), relative to the "
                               "scenario file; its content is part of the hash", None,
                          max_length=500, only=("sumo",)),
        "routes": Field(dict, "type net: the routes vehicles drive, by name: {edges: [edge "
                              "ids, each connected to the next], flow: veh/h}", None,
                        max_items=100, only=("sumo",), values=Field(dict, "route", schema={
                            "edges": Field(list, "edge ids in driving order", required=True,
                                           items=Field(str, "edge id", max_length=200),
                                           max_items=1000),
                            "flow": _num("demand on this route [veh/h]", required=True, lo=0,
                                         hi=10_000)})),
    }),
    "traffic": Field(dict, "background traffic", required=True, schema={
        "vehicles": _int("background vehicles at reset (highway) / on the ring (sumo)", 20, 0, 400),
        "density": _num("highway-env vehicles_density", 1.0, 0.1, 5, only=("highway",)),
        "flow": _num("main-road demand [veh/h]", 1800.0, 0, 10_000, only=("sumo",)),
        "ramp_flow": _num("on-ramp demand [veh/h]", 600.0, 0, 5000, only=("sumo",)),
        "drivers": Field(list, "mix of background driver types (shares sum to 1)", required=True,
                         items=Field(dict, "driver type", schema=DRIVER_TYPE)),
    }),
    "controlled": Field(dict, "which vehicles are agents", required=True, schema={
        "count": _int("controlled vehicles (highway: at reset; sumo: first to depart)", None, 1,
                      200),
        "fraction": _num("probability a departing vehicle is controlled (sumo)", None, 0, 1,
                         only=("sumo",)),
        "max_agents": _int("cap on controlled vehicles per episode", None, 1, 500),
    }),
    "expert": Field(dict, "the rule-based expert's parameters", schema=DRIVER, default={}),
    "observation": Field(dict, "ego-centric observation", default={}, schema={
        "neighbours": _int("K nearest vehicles observed", 6, 0, 16),
        "radius": _num("perception radius [m]", 80.0, 10, 300),
        "ego_features": Field(list, "ego features", list(EGO_FEATURES),
                              items=Field(str, "feature", choices=EGO_FEATURES)),
        "neighbour_features": Field(list, "per-neighbour features", list(NEIGHBOUR_FEATURES),
                                    items=Field(str, "feature", choices=NEIGHBOUR_FEATURES)),
        "distance_scale": _num("metres per unit in the observation", 50.0, 1, 500),
        "speed_scale": _num("m/s per unit in the observation", 30.0, 1, 100),
        "lane_neighbours": Field(bool, "opt-in: leader and follower in the own lane and each side "
                                       "lane: present, gap along the lane, speed difference, "
                                       "lateral speed (a lane change in progress)", False),
        "lane_end": Field(bool, "opt-in: whether the own lane ends ahead (on-ramp, lane drop), "
                                "the distance to its end and the side to leave it by", False),
        "route": Field(bool, "opt-in: the route's next and final turn (sine and cosine of the "
                             "heading change) and the distance to the end of the lane", False),
        "signals": Field(bool, "opt-in: the next traffic light, red or yellow, and its distance",
                         False, only=("sumo",)),
        "junction": Field(bool, "opt-in: the junction ahead as the expert's yielding and crossing "
                                "rules see it: distance to the node or line, whether traffic "
                                "there makes them stop; inside a crossing, the vehicle whose path "
                                "meets ours", False, only=("highway",)),
        "target_lane": Field(bool, "opt-in: the leader on the lane the vehicle drives for when "
                                   "that is not its own (the next road's lane near a road's "
                                   "end, the side lane during a change): present, gap, speed "
                                   "difference", False, only=("highway",)),
    }),
    "action": Field(dict, "action space", required=True, schema={
        "mode": Field(str, "accel_lane (both simulators) or accel_steer (highway only)",
                      required=True, choices=ACTION_MODES),
        "accel_bins": _int("acceleration bins, evenly spaced over accel_range (accel_lane)", 10,
                           2, 41),
        "accel_range": Field(list, "[min, max] acceleration [m/s^2]", [-6.0, 3.0],
                             items=_num("bound", lo=-10, hi=10), length=2),
        "steer_max": _num("largest absolute steering angle [rad] (accel_steer)", 0.3, 0.01, 1.0,
                          only=("highway",)),
    }),
    "timing": Field(dict, "clocks", required=True, schema={
        "sim_step": _num("simulation step [s]", 0.1, 0.01, 1),
        "policy_step": _num("policy step [s]; a multiple of sim_step (accel_steer: at most 0.5)",
                            0.5, 0.01, 5),
        "horizon": _num("episode length [s]; a multiple of policy_step", 40.0, 1, 3600),
    }),
    "reward": Field(dict, "per-agent task reward", default={}, schema={
        "speed_weight": _num("reward per unit of speed / speed_limit", 1.0, 0, 10),
        "collision_penalty": _num("penalty on collision", 10.0, 0, 1000),
        "off_road_penalty": _num("penalty on leaving the road", 10.0, 0, 1000),
    }),
    "splits": Field(dict, "train plus shift splits: overrides of the fields above", required=True),
}

ROAD_TYPES = {"highway": ("highway", "merge", "roundabout", "intersection"),
              "sumo": ("ring", "onramp", "grid", "net")}
NET_FIELDS = ("net_file", "routes")  # road fields of type net, left out of the hash when unset
MAX_NET_BYTES = 50_000_000
SPLIT_FIXED = ("name", "backend", "splits", "version")  # a split may not change these


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the resolved configuration of every split and a content hash."""

    name: str
    file: Path
    backend: str
    hash: str
    splits: dict[str, dict[str, Any]] = field(repr=False)
    text: str = field(default="", repr=False, compare=False)  # the YAML it was read from
    base: Path | None = field(default=None, repr=False, compare=False)  # for relative paths

    def config(self, split: str = "train") -> dict[str, Any]:
        """The resolved configuration of ``split`` (a fresh deep copy)."""
        if split not in self.splits:
            raise ScenarioError(Problem(f"unknown split {split!r}; have {', '.join(self.splits)}",
                                        "splits", str(self.file)))
        return copy.deepcopy(self.splits[split])

    @property
    def action_mode(self) -> str:
        return self.splits["train"]["action"]["mode"]

    @property
    def max_agents(self) -> int:
        return max(cfg["controlled"]["max_agents"] for cfg in self.splits.values())

    @property
    def description(self) -> str:
        return self.splits["train"]["description"]


def _defaults(schema: Mapping[str, Field], data: Mapping[str, Any],
              backend: str) -> dict[str, Any]:
    """``data`` with every missing optional field of ``backend`` filled from the schema."""
    out: dict[str, Any] = {}
    for key, spec in schema.items():
        if backend not in _backends(spec):
            continue
        if key in data and data[key] is not None:
            value = copy.deepcopy(data[key])
        elif spec.default is not None:
            value = copy.deepcopy(spec.default)
        else:
            out[key] = None
            continue
        if spec.schema is not None and isinstance(value, dict):
            value = _defaults(spec.schema, value, backend)
        if spec.items is not None and spec.items.schema is not None and isinstance(value, list):
            value = [_defaults(spec.items.schema, v, backend) for v in value]
        out[key] = _as_float(spec.items if isinstance(value, list) else spec, value)
    return out


def _as_float(spec: Field | None, value: Any) -> Any:
    """Numbers as floats, so ``60`` and ``60.0`` resolve (and hash) the same."""
    if spec is None or spec.kind != (int, float):
        return value
    if isinstance(value, list):
        return [float(v) for v in value]
    return float(value)


def _deep_merge(base: dict[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _check_resolved(cfg: dict[str, Any], v: Validator, prefix: str) -> None:
    """Constraints across fields, on a resolved configuration (``prefix`` locates a split)."""

    def at(path: str) -> str:
        return f"{prefix}.{path}" if prefix else path

    backend = cfg["backend"]
    road = cfg["road"]["type"]
    if road not in ROAD_TYPES[backend]:
        v.problem(at("road.type"), f"{road!r} is not a {backend} road; use one of "
                                   f"{', '.join(ROAD_TYPES[backend])}")
    if backend == "sumo" and cfg["action"]["mode"] == "accel_steer":
        v.problem(at("action.mode"), "accel_steer needs highway-env; SUMO scenarios use accel_lane")
    if cfg["action"]["mode"] == "accel_steer" and cfg["timing"]["policy_step"] > MAX_STEER_HOLD:
        v.problem(at("timing.policy_step"), f"accel_steer holds each steering angle for a policy "
                                            f"step: at most {MAX_STEER_HOLD:g} s, got "
                                            f"{cfg['timing']['policy_step']:g} (the expert's "
                                            "steering is not stable for longer holds)")
    lo, hi = cfg["action"]["accel_range"]
    if not lo < 0 < hi:
        v.problem(at("action.accel_range"), f"needs min < 0 < max, got [{lo}, {hi}]")
    timing = cfg["timing"]
    for big, small in (("policy_step", "sim_step"), ("horizon", "policy_step")):
        ratio = timing[big] / timing[small]
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            v.problem(at(f"timing.{big}"), f"must be a whole multiple of timing.{small} "
                                           f"({timing[small]}), got {timing[big]}")
    drivers = cfg["traffic"]["drivers"]
    if not drivers:
        v.problem(at("traffic.drivers"), "needs at least one driver type")
    elif abs(sum(d["share"] for d in drivers) - 1.0) > 1e-6:
        v.problem(at("traffic.drivers"), "shares must sum to 1, got "
                                         f"{sum(d['share'] for d in drivers):g}")
    names = [d["name"] for d in drivers]
    if len(set(names)) != len(names):
        v.problem(at("traffic.drivers"), "driver type names must be unique")
    ctl = cfg["controlled"]
    if (ctl.get("count") is None) == (ctl.get("fraction") is None):
        v.problem(at("controlled"), "give exactly one of count or fraction")
    if ctl["max_agents"] is None:
        if ctl["count"] is None:
            v.problem(at("controlled.max_agents"), "required with fraction")
        else:
            ctl["max_agents"] = ctl["count"]
    elif ctl["count"] is not None and ctl["max_agents"] < ctl["count"]:
        v.problem(at("controlled.max_agents"), f"must be >= controlled.count ({ctl['count']})")
    if backend == "highway" and road != "highway" and cfg["road"]["length"] is not None:
        v.problem(at("road.length"), f"the highway-env {road} road has a fixed layout")
    if backend == "sumo":
        for key in NET_FIELDS:
            if (road == "net") != (cfg["road"][key] is not None):
                v.problem(at(f"road.{key}"), "required with road.type net" if road == "net"
                          else "only for road.type net (your own network)")


def _check_net(cfg: dict[str, Any], v: Validator, prefix: str, root: Path,
               checked: dict[str, Any]) -> None:
    """A type-net road's file (a SUMO network: its edges and connections) and routes that drive
    on it; records the file's absolute path and sha256 in the resolved road. ``checked`` keeps
    what earlier splits found, so a problem a split inherits is reported once."""
    road = cfg["road"]
    at = f"{prefix}.road" if prefix else "road"
    key = json.dumps([road["net_file"], road["routes"]], sort_keys=True)
    if key in checked:
        if checked[key] is not None:
            road["net_path"], road["net_sha256"] = checked[key]
        return
    checked[key] = None
    path = (root / road["net_file"]).resolve()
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
    sha256. Read with ElementTree (expat: no external entities, bounded entity expansion)."""
    from xml.etree import ElementTree

    if not path.is_file():
        return "no such file"
    if path.stat().st_size > MAX_NET_BYTES:
        return f"larger than {MAX_NET_BYTES // 1_000_000} MB"
    data = path.read_bytes()
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as exc:
        return f"not readable XML ({exc})"
    if root.tag != "net":
        return f"not a SUMO network (its root is <{root.tag}>, expected <net>)"
    edges = {e.get("id") for e in root.iter("edge") if e.get("function") in (None, "normal")}
    if not edges:
        return "has no edges"
    connections = {(c.get("from"), c.get("to")) for c in root.iter("connection")}
    return edges, connections, hashlib.sha256(data).hexdigest()


def _validate(data: dict[str, Any], file: Path, lines: Mapping[str, int],
              root: Path) -> dict[str, dict]:
    """The resolved configuration of every split; ``root``: where relative paths start."""
    backend = data.get("backend") if data.get("backend") in BACKENDS else None
    v = Validator(str(file), lines, backend)
    base = {k: val for k, val in data.items() if k != "splits"}
    v.mapping(data, SCHEMA, "", partial=False)
    splits = data.get("splits")
    base_ok = not v.problems  # else the splits are still checked, but not resolved on it
    if not isinstance(splits, dict) or "train" not in splits:
        if isinstance(splits, dict):  # else the schema has named it already
            v.problem("splits", "needs a 'train' split (and at least one shift split)")
        v.raise_problems(ScenarioError)
    if len(splits) < 2:
        v.problem("splits", "needs at least one shift split besides 'train'")
    split_schema = {k: f for k, f in SCHEMA.items() if k not in SPLIT_FIXED}
    resolved: dict[str, dict] = {}
    nets: dict[str, Any] = {}  # own networks checked, for the splits that inherit them
    base_found: set[tuple[str, str]] = set()  # train's cross-field problems
    # train first: a split's problem that only repeats the base's is reported once, there
    for split, override in sorted(splits.items(), key=lambda item: item[0] != "train"):
        path = f"splits.{split}"
        if override is None:
            override = {}
        if not isinstance(override, dict):
            v.problem(path, f"expected a mapping of overrides, got {type_name(override)}")
            continue
        for key in SPLIT_FIXED:
            if key in override:
                v.problem(f"{path}.{key}", "a split cannot change this field")
        before = len(v.problems)
        v.mapping({k: o for k, o in override.items() if k not in SPLIT_FIXED}, split_schema,
                  path, partial=True)
        if len(v.problems) > before or not base_ok:
            continue
        cfg = _defaults(SCHEMA, _deep_merge(base, override), data["backend"])
        cfg["splits"] = None
        before = len(v.problems)
        prefix = path if split != "train" else ""
        _check_resolved(cfg, v, prefix)
        if cfg["road"]["type"] == "net" and len(v.problems) == before:
            _check_net(cfg, v, prefix, root, nets)
        if prefix:  # a problem the split only inherits from the base was reported there
            found = v.problems[before:]
            del v.problems[before:]
            v.problems += [p for p in found if (p.field.removeprefix(prefix + "."), p.what)
                           not in base_found]
        else:
            base_found = {(p.field, p.what) for p in v.problems[before:]}
        del cfg["splits"]
        cfg["split"] = split
        resolved[split] = cfg
    v.raise_problems(ScenarioError)
    return resolved


# --- public API -------------------------------------------------------------------------------


def scenario_files() -> list[Path]:
    """The default suite's scenario files, sorted by name."""
    return sorted(SCENARIO_DIR.glob("*.yaml"))


def resolve_path(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.exists() or "/" in text:
        return path
    candidate = SCENARIO_DIR / f"{text}.yaml"
    if candidate.exists():
        return candidate
    known = [p.stem for p in scenario_files()]
    close = difflib.get_close_matches(text, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    own = next((f for f in (Path(f"{text}.yaml"), Path(f"{text}.yml")) if f.is_file()), None)
    if own is not None:
        hint = f"; did you mean your file {own}?"
    raise ScenarioError(Problem(f"unknown scenario{hint} (the suite's: {', '.join(known)}; "
                                "a scenario file of your own works by its path, e.g. "
                                f"{own or 'my_scenario.yaml'})", where=text))


def load_scenario(name_or_path: str | Path, **overrides: Any) -> Scenario:
    """Load and validate a scenario by suite name (``"highway"``) or by path to a YAML file.

    ``overrides`` are nested mappings merged into every split, e.g. ``traffic={"vehicles": 10}``,
    and validated like the file itself.
    """
    file = resolve_path(name_or_path)
    try:
        text = read_text(file)
    except InputError as err:
        raise ScenarioError.of(err) from None
    return scenario_from_text(text, file, base=file.parent, **overrides)


class _PlainDumper(yaml.SafeDumper):
    """Plain YAML: no anchors or aliases, which the strict reader caps."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def scenario_from_text(text: str, file: str | Path, base: Path | None = None,
                       **overrides: Any) -> Scenario:
    """``load_scenario`` of a scenario file's ``text`` (a dataset keeps its scenario so:
    ``data.datasets``); ``file`` is where problems are reported, ``base`` the directory
    a relative ``road.net_file`` is found in (default: ``file``'s). ``Scenario.text`` is the
    text, or with ``overrides`` the merged document, so that it loads to the same hash."""
    base = Path(file).parent if base is None else Path(base)
    try:
        data, lines = parse_yaml(text, str(file))
    except InputError as err:
        raise ScenarioError.of(err) from None
    if overrides:
        data = _deep_merge(data, overrides)
        text = yaml.dump(data, Dumper=_PlainDumper, sort_keys=False)
    splits = _validate(data, Path(file), lines, base)
    # The engine changes speed, not results (envs.highway.fast), so it does not change the hash;
    # nor do observation options left off, so scenarios (and datasets) from before they existed
    # keep their hashes.
    hashed = {name: _hashed(cfg) for name, cfg in splits.items()}
    canonical = json.dumps(hashed, sort_keys=True, separators=(",", ":"))
    digest = hashlib.sha256(canonical.encode()).hexdigest()[:16]
    return Scenario(name=data["name"], file=Path(file), backend=data["backend"], hash=digest,
                    splits=splits, text=text, base=base)


def _hashed(cfg: dict[str, Any]) -> dict[str, Any]:
    """What a split's content hash is taken over: no ``engine``, no observation option that is
    off, no vehicle size or own-network field that is unset (so the scenarios from before they
    existed keep their hashes), and an own network by its content, not where it lies."""
    out = {k: v for k, v in cfg.items() if k != "engine"}
    out["observation"] = {k: v for k, v in cfg["observation"].items()
                          if not (k in OBSERVATION_OPTIONS and not v)}
    if cfg["backend"] == "sumo":
        out["road"] = {k: v for k, v in cfg["road"].items()
                       if k != "net_path" and not (k in NET_FIELDS and v is None)}

        def sized(params: dict[str, Any]) -> dict[str, Any]:
            return {k: v for k, v in params.items() if not (k in VEHICLE_SIZE and v is None)}

        out["expert"] = sized(cfg["expert"])
        out["traffic"] = {**cfg["traffic"], "drivers": [
            {**d, "params": sized(d["params"])} for d in cfg["traffic"]["drivers"]]}
    return out


# Fields that only some road types read (the rest apply to every road of their backend).
ROAD_TYPE_FIELDS: dict[str, dict[str, tuple[str, ...]]] = {
    "road": {"lanes": ("highway", "ring", "onramp", "grid"),
             "length": ("highway", "ring", "onramp"), "ramp_length": ("onramp",),
             "grid_size": ("grid",), "block_length": ("grid",), "signal_cycle": ("grid",),
             "net_file": ("net",), "routes": ("net",)},
    "traffic": {"vehicles": ("highway", "merge", "roundabout", "intersection", "ring"),
                "flow": ("onramp", "grid"), "ramp_flow": ("onramp",)},
}


def applicable(cfg: dict[str, Any]) -> dict[str, Any]:
    """A resolved configuration with only the fields its road type reads (``scenarios show``);
    an unset vehicle size (the simulator's default) and where an own network lies are left
    out too."""
    out = copy.deepcopy(cfg)
    road = cfg["road"]["type"]
    for section, fields in ROAD_TYPE_FIELDS.items():
        for key, types in fields.items():
            if road not in types:
                out[section].pop(key, None)
    out["road"].pop("net_path", None)
    for params in [out["expert"], *(d["params"] for d in out["traffic"]["drivers"])]:
        for key in VEHICLE_SIZE:
            if params.get(key, 0) is None:
                del params[key]
    return out


def iter_scenarios() -> Iterator[Scenario]:
    for file in scenario_files():
        yield load_scenario(file)


def schema_markdown() -> str:
    """The field reference table of ``envs/scenarios/README.md``, generated from ``SCHEMA``."""

    def kind(spec: Field) -> str:
        kinds = spec.kind if isinstance(spec.kind, tuple) else (spec.kind,)
        return "number" if set(kinds) == {int, float} else type_name(kinds[0]()).split()[-1]

    def allowed(spec: Field) -> str:
        parts = []
        if spec.choices:
            parts.append(", ".join(map(str, spec.choices)))
        if spec.min is not None and spec.max is not None:
            parts.append(f"{spec.min:g} to {spec.max:g}")
        elif spec.min is not None:
            parts.append(f">= {spec.min:g}")
        if spec.rule:
            parts.append(spec.rule)
        if spec.items is not None and spec.items.choices:
            parts.append("any of " + ", ".join(spec.items.choices))
        return "; ".join(parts)

    def rows(schema: Mapping[str, Field], prefix: str = "") -> Iterator[str]:
        for key, spec in schema.items():
            default = "required" if spec.required else (
                "" if spec.default is None else f"`{json.dumps(spec.default)}`")
            only = "" if set(_backends(spec)) == set(BACKENDS) else f" ({spec.only[0]} only)"
            cells = [f"`{prefix}{key}`", kind(spec), default, allowed(spec), spec.doc + only]
            yield "| " + " | ".join(cells) + " |"
            if spec.schema:
                yield from rows(spec.schema, f"{prefix}{key}.")
            if spec.items is not None and spec.items.schema:
                yield from rows(spec.items.schema, f"{prefix}{key}[].")

    head = ["| field | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    return "\n".join(head + list(rows(SCHEMA))) + "\n"
