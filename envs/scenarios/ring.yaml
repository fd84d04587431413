# Sugiyama-style single-lane ring: 22 vehicles on 260 m; dawdling Krauss drivers (sigma, re-drawn
# every second: vType sigmaStep 1) make stop-and-go waves.
name: ring
version: 1
description: Single-lane ring road where stop-and-go waves emerge (SUMO)
backend: sumo
road:
  type: ring
  lanes: 1
  length: 260
  speed_limit: 30
traffic:
  vehicles: 18
  drivers:
    - {name: dawdler, share: 0.5, params: {model: Krauss, sigma: 1.0, target_speed: 30, accel_max: 1.5, decel_comfort: 3.0, min_gap: 2.5, time_gap: 1.0}}
    - {name: smooth, share: 0.5, params: {model: IDM, target_speed: 30, accel_max: 1.0, decel_comfort: 1.5, min_gap: 2.0, time_gap: 1.0}}
controlled:
  count: 4
expert:
  model: IDM
  target_speed: 30
  accel_max: 1.0
  decel_comfort: 1.5
  min_gap: 2.0
  time_gap: 1.0
observation:
  neighbours: 6
  radius: 80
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
  crowded:
    traffic: {vehicles: 24}
  dawdlers:
    traffic:
      drivers:
        - {name: dawdler, share: 1.0, params: {model: Krauss, sigma: 1.0, target_speed: 30, accel_max: 1.5, decel_comfort: 3.0, min_gap: 2.5, time_gap: 1.0}}
