"""highway-env backend: highway, merge, roundabout and intersection roads, one agent per vehicle.

Importing this package registers the backend (``envs.backends``) and its scenario fields without
importing highway-env; ``HighwayBackend`` and ``raw_benchmark`` load it when first used.
"""

from __future__ import annotations

from typing import Any

from roadmimic.core.userinput import Field, Validator
from roadmimic.envs.backends import Backend, number, register

ENGINES = ("fast", "stock")  # envs.highway.fast: identical trajectories, faster


def backend_class(cfg: dict[str, Any]) -> type:
    """The backend of the configured ``engine``: ``fast`` (``envs.highway.fast``) or ``stock``."""
    if cfg.get("engine", "fast") == "stock":
        from roadmimic.envs.highway.backend import HighwayBackend

        return HighwayBackend
    from roadmimic.envs.highway.fast import FastHighwayBackend

    return FastHighwayBackend


def _raw_benchmark(cfg: dict[str, Any], scenario: Any, steps: int, seed: int) -> dict:
    from roadmimic.envs.highway.backend import raw_benchmark

    return raw_benchmark(cfg, scenario, steps, seed)


def _check(cfg: dict[str, Any], v: Validator, prefix: str) -> None:
    road = cfg["road"]["type"]
    if road != "highway" and cfg["road"]["length"] is not None:
        v.problem(f"{prefix}.road.length" if prefix else "road.length",
                  f"the highway-env {road} road has a fixed layout")


BACKEND = register(Backend(
    name="highway", title="highway-env",
    road_types=("highway", "merge", "roundabout", "intersection"),
    env_class=backend_class, raw_benchmark=_raw_benchmark, start_method="fork",
    action_modes=("accel_lane", "accel_steer"),
    fields={
        "": {"engine": Field(str, "highway-env engine: fast (identical trajectories, faster) or "
                                  "stock (plain highway-env code paths); not part of the content "
                                  "hash", "fast", choices=ENGINES)},
        "traffic": {"density": number("highway-env vehicles_density", 1.0, 0.1, 5)},
        "observation": {
            "junction": Field(bool, "opt-in: the junction ahead as the expert's yielding and "
                                    "crossing rules see it: distance to the node or line, whether "
                                    "traffic there makes them stop; inside a crossing, the "
                                    "vehicle whose path meets ours", False),
            "target_lane": Field(bool, "opt-in: the leader on the lane the vehicle drives for "
                                       "when that is not its own (the next road's lane near a "
                                       "road's end, the side lane during a change): present, "
                                       "gap, speed difference", False),
        },
        "action": {"steer_max": number("largest absolute steering angle [rad] (accel_steer)",
                                       0.3, 0.01, 1.0)},
    },
    road_fields={"road.lanes": ("highway",), "road.length": ("highway",)},
    unhashed=("engine",),  # the engine changes speed, not results
    check=_check,
))


def __getattr__(name: str) -> Any:
    # the simulator loads on first use, not when the backend registers
    if name in ("HighwayBackend", "raw_benchmark"):
        from roadmimic.envs.highway import backend

        return getattr(backend, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BACKEND", "ENGINES", "HighwayBackend", "backend_class", "raw_benchmark"]
