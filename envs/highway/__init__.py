"""highway-env backend: highway, merge, roundabout and intersection roads, one agent per vehicle."""

from __future__ import annotations

from typing import Any

from roadmimic.envs.highway.backend import HighwayBackend, raw_benchmark


def backend_class(cfg: dict[str, Any]) -> type[HighwayBackend]:
    """The backend of the configured ``engine``: ``fast`` (``envs.highway.fast``) or ``stock``."""
    if cfg.get("engine", "fast") == "stock":
        return HighwayBackend
    from roadmimic.envs.highway.fast import FastHighwayBackend

    return FastHighwayBackend


__all__ = ["HighwayBackend", "backend_class", "raw_benchmark"]
