"""The SUMO backend (through libsumo): networks, demand, the per-vehicle backend, the expert.

Importing this package registers the backend (``envs.backends``) and its scenario fields
(``envs.sumo.schema``) without importing libsumo. ``SumoBackend`` implements ``envs.base.Backend``;
``raw_benchmark`` is the reference throughput of plain libsumo on the same network and demand
(``roadmimic perf``); both load libsumo when first used.
"""

from __future__ import annotations

from typing import Any

from roadmimic.envs.backends import Backend, register
from roadmimic.envs.sumo import schema


def _env_class(cfg: dict[str, Any]) -> type:
    from roadmimic.envs.sumo.backend import SumoBackend

    return SumoBackend


def _raw_benchmark(cfg: dict[str, Any], scenario: Any, steps: int, seed: int) -> dict:
    from roadmimic.envs.sumo.perf import raw_benchmark

    return raw_benchmark(cfg, scenario, steps, seed)


BACKEND = register(Backend(
    name="sumo", title="SUMO", road_types=("ring", "onramp", "grid", "net"),
    road_doc="ring, onramp, grid, net (your own network)",
    env_class=_env_class, raw_benchmark=_raw_benchmark,
    start_method="spawn",  # libsumo runs one simulation per process
    fields=schema.FIELDS, road_fields=schema.ROAD_FIELDS,
    located=("road.net_path",),
    unset_unhashed=("road.net_file", "road.routes", "driver.length", "driver.width"),
    check=schema.check, resolve=schema.resolve,
))


def __getattr__(name: str) -> Any:
    # libsumo loads on first use, not when the backend registers
    if name == "SumoBackend":
        return _env_class({})
    if name == "raw_benchmark":
        from roadmimic.envs.sumo.perf import raw_benchmark

        return raw_benchmark
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BACKEND", "SumoBackend", "raw_benchmark"]
