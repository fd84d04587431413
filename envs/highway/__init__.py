"""highway-env backend: highway, merge, roundabout and intersection roads, one agent per vehicle."""

from envs.highway.backend import HighwayBackend, raw_benchmark

__all__ = ["HighwayBackend", "raw_benchmark"]
