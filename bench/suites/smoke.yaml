# Seconds, for tests: one SUMO scenario, the references and two learners, tiny budgets.
name: smoke
version: 1
description: Seconds-long grid for the test suite (ring road, tiny budgets)
scenarios:
  - {name: ring, splits: [train, crowded]}
methods: [expert, random, constant_velocity, bc, dagger]
seeds: 2
demonstrations: {episodes: 2, seed: 0}
# 900 s is past the ring's horizon: an undefined (null) figure the board and verify must take
evaluation: {episodes: 1, seed: 1000, horizons: [1, 2, 4, 900]}
budget: {env_steps: 2000, expert_queries: 2000}
settings:
  bc: {epochs: 4, hidden: [32, 32]}
  dagger: {epochs: 3, hidden: [32, 32], rounds: 2, episodes_per_round: 1}
