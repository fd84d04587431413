"""The SUMO backend (through libsumo): networks, demand, the per-vehicle backend, the expert.

``SumoBackend`` implements ``envs.base.Backend``; ``raw_benchmark`` is the reference throughput of
plain libsumo on the same network and demand (``roadmimic perf``).
"""

from roadmimic.envs.sumo.backend import SumoBackend
from roadmimic.envs.sumo.perf import raw_benchmark

__all__ = ["SumoBackend", "raw_benchmark"]
