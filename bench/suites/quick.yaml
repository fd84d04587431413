# Every method on three reference scenarios (SUMO ring, highway-env highway and merge), 2 seeds,
# within 15 minutes on 2 cores. The methods that use the env (DAgger and the RL-based methods)
# train at one budget tier, 1e5 env agent-steps; the standard suite adds 1e6.
name: quick
version: 1
description: Every method on ring, highway and merge, 2 seeds, small budgets (<= 15 min on 2 cores)
scenarios:
  - {name: ring, splits: [train, crowded]}
  # cross-simulator shift, highway-env -> SUMO (5 s a run; SUMO -> highway-env would add a
  # highway evaluation, ~10 s, to every ring run: the standard suite has both directions)
  - {name: highway, splits: [train, dense], transfer: [ring]}
  - {name: merge, splits: [train]}
methods: [expert, random, constant_velocity, bc, dagger, apprenticeship, maxent, airl, gail, gaifo]
seeds: 2
demonstrations: {episodes: 10, seed: 0}
evaluation: {episodes: 3, seed: 1000, horizons: [1, 2, 4, 8, 16, 32]}
tiers:
  - {name: 1e5, env_steps: 100000, expert_queries: 100000}
settings:
  bc: {epochs: 30}
  dagger: {epochs: 15, rounds: 3, episodes_per_round: 2}
