"""Scenario files: a strict schema, splits, content hash.

A scenario is one YAML document under ``envs/scenarios/``, read by the strict reader of
``core.userinput``. ``load_scenario`` validates it against ``schema()`` (the common fields plus
each registered backend's own: ``envs.backends``) and resolves every split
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
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from roadmimic.core.userinput import (
    NAME,
    Field,
    InputError,
    Problem,
    Validator,
    name_field,
    parse_yaml,
    read_text,
    type_name,
)
from roadmimic.envs import backends
from roadmimic.envs.backends import PLAIN_RULE, PLAIN_TEXT, integer, number

SCENARIO_DIR = Path(__file__).parent / "scenarios"
ACTION_MODES = ("accel_lane", "accel_steer")  # what envs.actions codes; a backend offers some
MAX_STEER_HOLD = 0.5  # [s] longest accel_steer policy step: envs.highway.expert.held_steering


class ScenarioError(InputError):
    """Problems in a scenario file, each one line ``file:line: path: what``."""


_num, _int = number, integer


# Driver parameters shared by the expert and the background driver types (every backend; a
# backend adds its own in its "driver" piece). highway-env maps them onto IDMVehicle's class
# constants (per vehicle); SUMO onto vType attributes.
DRIVER = {
    "target_speed": _num("desired speed [m/s] (SUMO: vType maxSpeed)", 25.0, 1, 60),
    "time_gap": _num("desired time headway [s] (IDM T; SUMO tau)", 1.5, 0.1, 5),
    "min_gap": _num("standstill gap [m] (IDM s0; SUMO minGap)", 5.0, 0.5, 20),
    "accel_max": _num("maximum acceleration [m/s^2] (IDM a; SUMO accel)", 3.0, 0.1, 10),
    "decel_comfort": _num("comfortable deceleration [m/s^2] (IDM b; SUMO decel)", 5.0, 0.1, 10),
    "delta": _num("IDM acceleration exponent", 4.0, 1, 8),
    "politeness": _num("MOBIL politeness p", 0.1, 0, 1),
    "lane_change_threshold": _num("MOBIL threshold a_th [m/s^2]", 0.2, 0, 3),
}

DRIVER_TYPE = {
    "name": Field(str, "driver type name", required=True, max_length=200, pattern=PLAIN_TEXT,
                  rule=PLAIN_RULE),
    "share": _num("fraction of background vehicles of this type", required=True, lo=0, hi=1),
    "params": Field(dict, "driver parameters (as for expert)", schema=DRIVER, default={}),
}

EGO_FEATURES = ("speed", "accel", "heading", "lane_offset", "left_lane", "right_lane")
NEIGHBOUR_FEATURES = ("present", "dx", "dy", "dvx", "dvy", "heading")
# Opt-in observation blocks (envs.observation), appended after the neighbours when switched on;
# off, the observation and the scenario hash are what they were without them. The first three
# are common fields; a backend offers the others in its "observation" piece.
OBSERVATION_OPTIONS = ("lane_neighbours", "lane_end", "route", "signals", "junction",
                       "target_lane")

# The fields every backend has; schema() adds each registered backend's own.
COMMON: dict[str, Field] = {
    "name": name_field("scenario id", required=True),
    "version": _int("behaviour version; bump when the simulation changes", 1, 1),
    "description": Field(str, "one-line summary", "", pattern=PLAIN_TEXT, rule=PLAIN_RULE),
    "backend": Field(str, "simulator", required=True),  # choices: the registered backends
    "road": Field(dict, "road or network", required=True, schema={
        "type": Field(str, "", required=True),  # doc: each backend's road types
        "lanes": _int("lanes per direction", 2, 1, 6),
        "length": _num("road length / ring circumference [m]", None, 50, 20_000),
        "speed_limit": _num("speed limit [m/s]", 30.0, 5, 60),
    }),
    "traffic": Field(dict, "background traffic", required=True, schema={
        "vehicles": _int("background vehicles at reset (highway) / on the ring (sumo)", 20, 0, 400),
        "drivers": Field(list, "mix of background driver types (shares sum to 1)", required=True,
                         items=Field(dict, "driver type", schema=DRIVER_TYPE)),
    }),
    "controlled": Field(dict, "which vehicles are agents", required=True, schema={
        "count": _int("controlled vehicles (highway: at reset; sumo: first to depart)", None, 1,
                      200),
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
    }),
    "action": Field(dict, "action space", required=True, schema={
        "mode": Field(str, "accel_lane (both simulators) or accel_steer (highway only)",
                      required=True, choices=ACTION_MODES),
        "accel_bins": _int("acceleration bins, evenly spaced over accel_range (accel_lane)", 10,
                           2, 41),
        "accel_range": Field(list, "[min, max] acceleration [m/s^2]", [-6.0, 3.0],
                             items=_num("bound", lo=-10, hi=10), length=2),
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
    # at most as many splits as a RunResult holds (bench.runs.results)
    "splits": Field(dict, "train plus shift splits: overrides of the fields above", required=True,
                    max_items=32),
}
# A backend's own fields of a section go just before this common field (else at its end), so a
# resolved configuration keeps the order `scenarios show` has always printed.
SLOTS = {"": "road", "traffic": "drivers", "controlled": "max_agents"}
SPLIT_FIXED = ("name", "backend", "splits", "version")  # a split may not change these

_SCHEMAS: dict[str | None, dict[str, Field]] = {}  # of the registry's generation below
_SCHEMAS_OF = {"generation": -1}


def schema(backend: str | None = None) -> dict[str, Field]:
    """The scenario schema: ``COMMON`` plus every registered backend's own fields, each marked
    with the backends that have it (``Field.only``). With ``backend``, a field both it and
    another backend have is its own definition."""
    generation = backends.generation()
    if _SCHEMAS_OF["generation"] != generation:
        _SCHEMAS.clear()
        _SCHEMAS_OF["generation"] = generation
    if backend not in _SCHEMAS:
        _SCHEMAS[backend] = _build_schema(backend)
    return _SCHEMAS[backend]


SECTIONS = ("", "road", "traffic", "controlled", "observation", "action", "driver")


def _build_schema(variant: str | None) -> dict[str, Field]:
    regs = backends.registered()
    for b in regs:  # a backend's mistake, loud: else its fields would be left out unseen
        commons = {"": COMMON, "driver": DRIVER}
        for name, fields in b.fields.items():
            if name not in SECTIONS:
                raise ValueError(f"backend {b.name}: no scenario section {name!r}; its fields "
                                 f"go in {', '.join(map(repr, SECTIONS))}")
            common = commons.get(name) or COMMON[name].schema or {}
            if set(fields) & set(common):
                raise ValueError(f"backend {b.name}: {sorted(set(fields) & set(common))} of "
                                 f"{name!r} are common fields")
    ordered = sorted(regs, key=lambda b: b.name != variant)  # its own definitions first

    def section(name: str, common: Mapping[str, Field]) -> dict[str, Field]:
        own: dict[str, Field] = {}
        for b in regs:  # registration order
            for key in b.fields.get(name, {}):
                if key in common or key in own:
                    continue
                owners = tuple(o.name for o in regs if key in o.fields.get(name, {}))
                spec = next(o.fields[name][key] for o in ordered if key in o.fields.get(name, {}))
                own[key] = replace(spec, only=owners)
        out: dict[str, Field] = {}
        for key, spec in common.items():
            if key == SLOTS.get(name):
                out.update(own)
            out[key] = spec
        out.update(own)  # a no-op when placed at the slot
        return out

    driver = section("driver", DRIVER)
    driver_type = {**DRIVER_TYPE, "params": replace(DRIVER_TYPE["params"], schema=driver)}
    traffic = COMMON["traffic"].schema
    drivers = traffic["drivers"]
    road = COMMON["road"].schema
    road_doc = "; ".join(f"{b.name}: {b.road_doc or ', '.join(b.road_types)}" for b in regs)
    sections = {
        "backend": replace(COMMON["backend"], choices=tuple(b.name for b in regs)),
        "road": replace(COMMON["road"], schema=section("road", {
            **road, "type": replace(road["type"], doc=road_doc)})),
        "traffic": replace(COMMON["traffic"], schema=section("traffic", {
            **traffic, "drivers": replace(drivers, items=replace(drivers.items,
                                                                 schema=driver_type))})),
        "expert": replace(COMMON["expert"], schema=driver),
        **{name: replace(COMMON[name], schema=section(name, COMMON[name].schema))
           for name in ("controlled", "observation", "action")},
    }
    return section("", {key: sections.get(key, spec) for key, spec in COMMON.items()})


def __getattr__(name: str) -> Any:
    # computed from the registry, so a backend registered later is part of them
    if name == "SCHEMA":
        return schema()
    if name == "BACKENDS":
        return backends.names()
    if name == "ROAD_TYPES":
        return {b.name: b.road_types for b in backends.registered()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
        if spec.only is not None and backend not in spec.only:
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

    backend = backends.get(cfg["backend"])
    road = cfg["road"]["type"]
    if road not in backend.road_types:
        v.problem(at("road.type"), f"{road!r} is not a {backend.name} road; use one of "
                                   f"{', '.join(backend.road_types)}")
    mode = cfg["action"]["mode"]
    if mode not in backend.action_modes:
        offer = [b.title for b in backends.registered() if mode in b.action_modes]
        v.problem(at("action.mode"), f"{mode} needs {' or '.join(offer) or 'another backend'}; "
                                     f"{backend.title} scenarios use "
                                     f"{', '.join(backend.action_modes)}")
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
    if backend.check is not None:
        backend.check(cfg, v, prefix)


def _validate(data: dict[str, Any], file: Path, lines: Mapping[str, int],
              root: Path) -> dict[str, dict]:
    """The resolved configuration of every split; ``root``: where relative paths start."""
    backend = data.get("backend") if data.get("backend") in backends.names() else None
    full = schema(backend)
    v = Validator(str(file), lines, backend)
    base = {k: val for k, val in data.items() if k != "splits"}
    v.mapping(data, full, "", partial=False)
    splits = data.get("splits")
    base_ok = not v.problems  # else the splits are still checked, but not resolved on it
    if not isinstance(splits, dict) or "train" not in splits:
        if isinstance(splits, dict):  # else the schema has named it already
            v.problem("splits", "needs a 'train' split (and at least one shift split)")
        v.raise_problems(ScenarioError)
    if len(splits) < 2:
        v.problem("splits", "needs at least one shift split besides 'train'")
    split_schema = {k: f for k, f in full.items() if k not in SPLIT_FIXED}
    resolved: dict[str, dict] = {}
    files: dict[str, Any] = {}  # the backend's files checked, for the splits that inherit them
    base_found: set[tuple[str, str]] = set()  # train's cross-field problems
    # train first: a split's problem that only repeats the base's is reported once, there
    for split, override in sorted(splits.items(), key=lambda item: item[0] != "train"):
        path = f"splits.{split}"
        if override is None:
            override = {}
        if not isinstance(override, dict):
            v.problem(path, f"expected a mapping of overrides, got {type_name(override)}")
            continue
        before = len(v.problems)  # a fixed field changed: the split is not resolved either
        for key in SPLIT_FIXED:
            if key in override:
                v.problem(f"{path}.{key}", "a split cannot change this field")
        v.mapping({k: o for k, o in override.items() if k not in SPLIT_FIXED}, split_schema,
                  path, partial=True)
        if len(v.problems) > before or not base_ok:
            continue
        cfg = _defaults(full, _deep_merge(base, override), data["backend"])
        cfg["splits"] = None
        before = len(v.problems)
        prefix = path if split != "train" else ""
        _check_resolved(cfg, v, prefix)
        resolve = backends.get(data["backend"]).resolve
        if resolve is not None and len(v.problems) == before:
            resolve(cfg, v, prefix, root, files)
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
    """The file a scenario argument names. A bare name (no ``/``, no ``.yaml`` or ``.yml``) is
    always the suite's scenario: a file of that name in the working directory must not stand in
    for it unseen. A file of one's own is named by a path: ``./ring``, ``ring.yaml``, ``dir/ring``.
    Pass a user's argument as the ``str`` it was: ``Path("./ring")`` is the bare ``ring``."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or "/" in text:
        # "./ring" is a path; as a Path it would print, and be passed on, as the bare name
        return path if path.suffix in (".yaml", ".yml") or "/" in str(path) else path.absolute()
    candidate = SCENARIO_DIR / f"{text}.yaml"
    if NAME.fullmatch(text) and candidate.is_file():
        return candidate
    known = [p.stem for p in scenario_files()]
    close = difflib.get_close_matches(text, known, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    own = next((str(f) for f in (Path(f"{text}.yaml"), Path(f"{text}.yml")) if _is_file(f)),
               f"./{text}" if _is_file(path) else None)
    if own is not None:
        hint = f"; did you mean your file {own}?"
    raise ScenarioError(Problem(f"unknown scenario{hint} (the suite's: {', '.join(known)}; "
                                "a scenario file of your own works by its path, e.g. "
                                f"{own or 'my_scenario.yaml'})", where=text))


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except (OSError, ValueError):  # a name too long, or with a NUL
        return False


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
    hashed = {name: _hashed(cfg) for name, cfg in splits.items()}
    canonical = json.dumps(hashed, sort_keys=True, separators=(",", ":"))
    digest = hashlib.sha256(canonical.encode()).hexdigest()[:16]
    return Scenario(name=data["name"], file=Path(file), backend=data["backend"], hash=digest,
                    splits=splits, text=text, base=base)


def _places(cfg: dict[str, Any], path: str) -> list[tuple[dict[str, Any], str]]:
    """The mappings and key a backend's field path (``road.net_path``, ``engine``) names in a
    resolved split; ``driver.KEY`` is in the expert's and every driver type's parameters."""
    section, _, key = path.rpartition(".")
    if section == "driver":
        found = [cfg["expert"], *(d["params"] for d in cfg["traffic"]["drivers"])]
    else:
        found = [cfg if not section else cfg.get(section)]
    return [(d, key) for d in found if isinstance(d, dict) and key in d]


def _drop(cfg: dict[str, Any], paths: Iterable[str], *, unset_only: bool = False) -> None:
    """Remove the fields ``paths`` name from ``cfg`` (``unset_only``: those that are ``None``)."""
    for path in paths:
        for d, key in _places(cfg, path):
            if not unset_only or d[key] is None:
                del d[key]


def _hashed(cfg: dict[str, Any]) -> dict[str, Any]:
    """What a split's content hash is taken over: not what the backend leaves out of it (the
    highway-env ``engine``: speed, not results), no observation option that is off and no field
    the backend keeps out while unset (so the scenarios from before they existed keep their
    hashes), and a file by its content, not where it lies."""
    backend = backends.get(cfg["backend"])
    out = copy.deepcopy(cfg)
    out["observation"] = {k: v for k, v in cfg["observation"].items()
                          if not (k in OBSERVATION_OPTIONS and not v)}
    _drop(out, (*backend.unhashed, *backend.located))
    _drop(out, backend.unset_unhashed, unset_only=True)
    return out


def applicable(cfg: dict[str, Any]) -> dict[str, Any]:
    """A resolved configuration with only the fields its road type reads (``scenarios show``);
    fields the backend keeps out of the hash while unset (a vehicle size: the simulator's
    default) and where a file lies are left out too."""
    out = copy.deepcopy(cfg)
    backend = backends.get(cfg["backend"])
    road = cfg["road"]["type"]
    for path, types in backend.road_fields.items():
        if road not in types:
            for d, key in _places(out, path):
                del d[key]
    _drop(out, backend.located)
    _drop(out, backend.unset_unhashed, unset_only=True)
    return out


def iter_scenarios() -> Iterator[Scenario]:
    for file in scenario_files():
        yield load_scenario(file)


def schema_markdown() -> str:
    """The field reference table of ``envs/scenarios/README.md``, generated from ``schema()``:
    the common fields and every backend's own, marked with the backends that have them."""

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
            only = "" if spec.only is None else f" ({', '.join(spec.only)} only)"
            cells = [f"`{prefix}{key}`", kind(spec), default, allowed(spec), spec.doc + only]
            yield "| " + " | ".join(cells) + " |"
            if spec.schema:
                yield from rows(spec.schema, f"{prefix}{key}.")
            if spec.items is not None and spec.items.schema:
                yield from rows(spec.items.schema, f"{prefix}{key}[].")

    head = ["| field | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    return "\n".join(head + list(rows(schema()))) + "\n"
