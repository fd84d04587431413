# Unsignalised four-way intersection; agents cross, turn left or right among crossing traffic.
name: intersection
version: 1
description: Unsignalised four-way intersection with crossing and turning traffic (highway-env)
backend: highway
road:
  type: intersection
  speed_limit: 10
traffic:
  vehicles: 8
  drivers:
    - {name: normal, share: 0.7, params: {target_speed: 9, time_gap: 1.5}}
    - {name: bold, share: 0.3, params: {target_speed: 10, time_gap: 0.9, min_gap: 2.5}}
controlled:
  count: 3
expert:
  target_speed: 9
  time_gap: 1.5
observation:
  neighbours: 6
  radius: 60
  route: true             # the next turn and the exit: which way the expert is going
  lane_neighbours: true   # leader and follower per lane: IDM's and MOBIL's inputs
  junction: true          # the junction ahead as the yielding and crossing rules see it (scenarios README)
action:
  mode: accel_lane
  accel_bins: 10
  accel_range: [-6, 3]
timing:
  sim_step: 0.1
  policy_step: 0.5
  horizon: 20            # room to yield and still cross
splits:
  train: {}
  busy:
    traffic: {vehicles: 14}
  bold:
    traffic:
      drivers:
        - {name: bold, share: 1.0, params: {target_speed: 10, time_gap: 0.7, min_gap: 2.0}}
