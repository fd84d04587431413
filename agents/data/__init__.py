"""The demonstrations layer, between the scenarios (``roadmimic.envs``) and the methods.

``transitions`` is the form the methods learn from, ``rollout.collect`` the one home of episode
collection (demonstrations, DAgger's rounds, evaluation), ``drivers`` the calibration policies
that drive scenarios, and ``datasets`` the on-disk demonstrations format with its generation,
checking and loading. Nothing here imports the methods (``roadmimic.agents``) or the benchmark
(``roadmimic.bench``); a test keeps it so.
"""
