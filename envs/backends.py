"""The simulators a scenario runs on: one ``Backend`` description each, registered by the
simulator's own package (``envs/highway``, ``envs/sumo``).

A backend owns the scenario fields only it has (its schema piece: defaults, bounds, docs), its road
types and action modes, its rules across fields, and how to build its env backend, run its raw
benchmark (``roadmimic perf env``) and start sampling workers. The scenario schema
(``envs.scenario.schema``) is the common part plus every registered piece. Registering imports no
simulator: the factories import it when they are called, so ``import roadmimic.envs`` stays light.

A scenario file's ``backend:`` is looked up here, never imported: only the packages in ``BUILTIN``
(and whatever the user's own code registers with ``register``) are ever loaded.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from roadmimic.core.userinput import Field, Validator

# The packages that register the built-in backends (each calls ``register`` on import).
BUILTIN = ("roadmimic.envs.highway", "roadmimic.envs.sumo")
START_METHODS = ("fork", "spawn")
# Strings of a scenario that name a file or go into a simulator's files: no control characters (a
# NUL cannot name a file, XML cannot hold most of them, a terminal acts on escapes); a path is not
# empty either.
PLAIN_TEXT = re.compile(r"[^\x00-\x1f\x7f-\x9f]*")
PLAIN_RULE = "text without control characters"
PLAIN_PATH = re.compile(r"[^\x00-\x1f\x7f-\x9f]+")
PATH_RULE = "a file path without control characters"

# (resolved split, validator, prefix of the split's fields: "" for train, "splits.NAME" else)
Check = Callable[[dict[str, Any], Validator, str], None]
# ... and the directory relative paths start from, and what earlier splits found (a cache)
Resolve = Callable[[dict[str, Any], Validator, str, Any, dict[str, Any]], None]


def number(doc: str, default: float | None = None, lo: float | None = None,
           hi: float | None = None, **kw: Any) -> Field:
    """A number field (int or float) from ``lo`` to ``hi``."""
    return Field((int, float), doc, default=default, min=lo, max=hi, **kw)


def integer(doc: str, default: int | None = None, lo: int | None = None,
            hi: int | None = None, **kw: Any) -> Field:
    """A whole-number field from ``lo`` to ``hi``."""
    return Field(int, doc, default=default, min=lo, max=hi, **kw)


@dataclass(frozen=True)
class Backend:
    """One simulator, as the scenario schema, ``envs.make`` and the tools see it.

    ``fields`` maps a section of the scenario (``""`` the top level, ``"road"``, ``"traffic"``,
    ``"controlled"``, ``"observation"``, ``"action"``, ``"driver"`` the driver parameters of the
    expert and of every driver type) to the fields only this backend has. Paths below name a
    field as ``section.key`` (``road.net_path``, ``driver.length``; ``engine`` at the top).
    """

    name: str
    title: str  # the simulator's name in messages ("highway-env")
    road_types: tuple[str, ...]
    env_class: Callable[[dict[str, Any]], type]  # a resolved split -> its envs.base.Backend
    raw_benchmark: Callable[..., dict]  # (cfg, scenario, steps, seed): plain-simulator figures
    start_method: str  # how sampling workers start on Linux: fork, or spawn (elsewhere: spawn)
    action_modes: tuple[str, ...] = ("accel_lane",)
    fields: Mapping[str, Mapping[str, Field]] = field(default_factory=dict)
    road_doc: str = ""  # the road types as the schema reference lists them (default: by name)
    # fields read only by some of the road types (else every road type reads them)
    road_fields: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    unhashed: tuple[str, ...] = ()  # paths never part of the content hash (results unchanged)
    located: tuple[str, ...] = ()  # resolved paths of where a file lies: not hashed, not shown
    # paths left out of the hash (and of `scenarios show`) while unset, so the scenarios from
    # before the field existed keep their hashes
    unset_unhashed: tuple[str, ...] = ()
    check: Check | None = None  # rules across fields, after the common ones
    resolve: Resolve | None = None  # reads the files a split names, when it has no problem

    def __post_init__(self) -> None:
        if self.start_method not in START_METHODS:
            raise ValueError(f"backend {self.name}: start_method must be one of "
                             f"{', '.join(START_METHODS)}, got {self.start_method!r}")


_REGISTRY: dict[str, Backend] = {}
_STATE = {"generation": 0, "loaded": False}


def register(backend: Backend) -> Backend:
    """Add ``backend`` (or replace the one of its name); the scenario schema includes it from now
    on. Returns it, so a package can write ``BACKEND = register(Backend(...))``."""
    _REGISTRY[backend.name] = backend
    _STATE["generation"] += 1
    return backend


def generation() -> int:
    """A number that changes whenever a backend is registered (for caches of the schema)."""
    _load_builtin()
    return _STATE["generation"]


def _load_builtin() -> None:
    if not _STATE["loaded"]:
        _STATE["loaded"] = True
        for package in BUILTIN:
            importlib.import_module(package)


def registered() -> tuple[Backend, ...]:
    """Every registered backend, in registration order (the built-in ones first)."""
    _load_builtin()
    return tuple(_REGISTRY.values())


def names() -> tuple[str, ...]:
    """The names a scenario's ``backend`` may take."""
    return tuple(b.name for b in registered())


def get(name: str) -> Backend:
    """The backend called ``name``; ``KeyError`` naming the known ones otherwise (a scenario's
    ``backend`` is checked against ``names()`` before it gets here)."""
    _load_builtin()
    if name not in _REGISTRY:
        raise KeyError(f"unknown backend {name!r}; have {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def env_class(cfg: dict[str, Any]) -> type:
    """The ``envs.base.Backend`` class that runs resolved split ``cfg`` (imports its simulator)."""
    return get(cfg["backend"]).env_class(cfg)


def raw_benchmark(name: str) -> Callable[..., dict]:
    """Backend ``name``'s plain-simulator benchmark, ``(cfg, scenario, steps, seed) -> dict``."""
    return get(name).raw_benchmark


def start_method(name: str, platform: str) -> str:
    """How sampling workers of backend ``name`` start on ``platform`` (``sys.platform``): the
    backend's own method on Linux, ``spawn`` elsewhere (fork is unsafe on macOS)."""
    return get(name).start_method if platform.startswith("linux") else "spawn"


def option_backends() -> dict[str, tuple[str, ...] | None]:
    """Each opt-in observation block and the backends that have it (``None``: every backend),
    for the command line's help."""
    from roadmimic.envs.scenario import OBSERVATION_OPTIONS, schema

    observation = schema()["observation"].schema or {}
    return {o: observation[o].only for o in OBSERVATION_OPTIONS if o in observation}
