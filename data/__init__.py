"""The demonstrations layer, between the scenarios (``roadmimic.envs``) and the methods.

``transitions`` is the form the methods learn from, ``rollout.collect`` the one home of episode
collection (demonstrations, DAgger's rounds, evaluation), ``drivers`` the calibration policies
that drive scenarios, and ``datasets`` the on-disk demonstrations format with its generation,
checking and loading. Nothing here imports the methods (``roadmimic.agents``) or the benchmark
(``roadmimic.bench``); importing it loads neither (``tests/test_layers.py``).
"""

# first: the numeric platform is pinned before numpy loads (core/numerics.py)
from roadmimic.core import numerics  # noqa: F401  # isort: skip
