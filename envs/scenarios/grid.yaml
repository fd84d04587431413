# 3x3 grid of signalised intersections; agents must stop at red lights and queue.
name: grid
version: 1
description: Signalised 3x3 city grid with turning traffic (SUMO)
backend: sumo
road:
  type: grid
  lanes: 1
  grid_size: 3
  block_length: 150
  speed_limit: 14
  signal_cycle: 60
traffic:
  flow: 1400
  drivers:
    - {name: car, share: 0.8, params: {model: IDM, target_speed: 14, time_gap: 1.2, min_gap: 2.5}}
    - {name: dawdler, share: 0.2, params: {model: Krauss, sigma: 0.5, target_speed: 12, time_gap: 1.5}}
controlled:
  fraction: 0.25
  max_agents: 40
expert:
  model: IDM
  target_speed: 14
  time_gap: 1.2
  min_gap: 2.5
observation:
  neighbours: 6
  radius: 60
  signals: true           # the next light, red or yellow, and its distance: what the expert stops for
  route: true             # the next turn and the distance to the junction (scenarios README)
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
    traffic: {flow: 2000}
  short_cycle:
    road: {signal_cycle: 40}
