# Highway with an on-ramp that ends: ramp vehicles must merge. Continuous acceleration + steering.
name: merge
version: 2  # 2: the expert steers a standing car by its observation (held_steering)
description: On-ramp merge onto a two-lane highway with continuous acceleration and steering (highway-env)
backend: highway
road:
  type: merge
  speed_limit: 30
traffic:
  vehicles: 10
  drivers:
    - {name: normal, share: 0.7, params: {target_speed: 25, time_gap: 1.5}}
    - {name: timid, share: 0.3, params: {target_speed: 20, time_gap: 2.2, politeness: 0.6}}
controlled:
  count: 4
expert:
  target_speed: 25
  time_gap: 1.2
observation:
  neighbours: 6
action:
  mode: accel_steer
  accel_range: [-6, 3]
  steer_max: 0.3
timing:
  sim_step: 0.1
  policy_step: 0.1       # accel_steer allows holds up to 0.5 s (envs/scenarios/README.md)
  horizon: 20
splits:
  train: {}
  dense:
    traffic: {vehicles: 18}
  polite:
    traffic:
      drivers:
        - {name: polite, share: 1.0, params: {target_speed: 23, time_gap: 2.0, politeness: 1.0}}
