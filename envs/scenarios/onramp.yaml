# Three-lane freeway with an on-ramp whose acceleration lane ends: merging and weaving.
name: onramp
version: 1
description: Three-lane freeway with an on-ramp and a lane drop at the merge (SUMO)
backend: sumo
road:
  type: onramp
  lanes: 3
  length: 1200
  ramp_length: 250
  speed_limit: 33
traffic:
  flow: 3000
  ramp_flow: 600
  drivers:
    - {name: car, share: 0.8, params: {model: IDM, target_speed: 33, time_gap: 1.2}}
    - {name: slow, share: 0.2, params: {model: Krauss, sigma: 0.4, target_speed: 25, accel_max: 1.5, time_gap: 1.6}}
controlled:
  fraction: 0.25
  max_agents: 40
expert:
  model: IDM
  target_speed: 33
  time_gap: 1.2
observation:
  neighbours: 6
  lane_neighbours: true   # leader and follower per lane: what MOBIL acts on (scenarios README)
action:
  mode: accel_lane
  accel_bins: 10
  accel_range: [-6, 3]
timing:
  sim_step: 0.1
  policy_step: 0.5
  horizon: 60
splits:
  train: {}
  rush:
    traffic: {flow: 4500, ramp_flow: 900}
  trucks:
    traffic:
      drivers:
        - {name: car, share: 0.6, params: {model: IDM, target_speed: 33, time_gap: 1.2}}
        - {name: truck, share: 0.4, params: {model: Krauss, target_speed: 22, accel_max: 0.8, decel_comfort: 3, time_gap: 2.0, min_gap: 3}}
