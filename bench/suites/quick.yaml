# Every method on three reference scenarios (SUMO ring, highway-env highway and merge), 2 seeds,
# within 15 minutes on 2 cores. The RL-based methods (apprenticeship, AIRL, GAIL, GAIfO) get
# only a few PPO rollouts at this budget, so their figures here are far from their best: the
# standard suite is the one to read for them.
name: quick
version: 1
description: Every method on ring, highway and merge, 2 seeds, small budgets (<= 15 min on 2 cores)
scenarios:
  - {name: ring, splits: [train, crowded]}
  # cross-simulator shift, highway-env -> SUMO (5 s a run; SUMO -> highway-env would add a
  # highway evaluation, ~10 s, to every ring run: the standard suite has both directions)
  - {name: highway, splits: [train, dense], transfer: [ring]}
  - {name: merge, splits: [train]}
methods: [expert, random, constant_velocity, bc, dagger, apprenticeship, airl, gail, gaifo]
seeds: 2
demonstrations: {episodes: 10, seed: 0}
evaluation: {episodes: 3, seed: 1000, horizons: [1, 2, 4, 8, 16, 32]}
budget: {env_steps: 4096, expert_queries: 4096}
settings:
  bc: {epochs: 30}
  dagger: {epochs: 15, rounds: 3, episodes_per_round: 2}
