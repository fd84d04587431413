# Two-lane roundabout with four entries; agents enter, circulate and exit.
name: roundabout
version: 2  # 2: observes the leader on the lane it drives for (target_lane)
description: Two-lane roundabout with yielding at entries (highway-env)
backend: highway
road:
  type: roundabout
  speed_limit: 16
traffic:
  vehicles: 8
  drivers:
    - {name: normal, share: 0.7, params: {target_speed: 12, time_gap: 1.5}}
    - {name: hurried, share: 0.3, params: {target_speed: 15, time_gap: 1.0, min_gap: 3}}
controlled:
  count: 3
expert:
  target_speed: 12
  time_gap: 1.5
observation:
  neighbours: 6
  radius: 60
  route: true             # the next turn and the exit: which way the expert is going
  lane_neighbours: true   # leader and follower per lane: IDM's and MOBIL's inputs
  junction: true          # the junction ahead as the yielding and crossing rules see it (scenarios README)
  target_lane: true       # the leader on the next road's lane, which the expert follows near a road's end
action:
  mode: accel_lane
  accel_bins: 10
  accel_range: [-6, 3]
timing:
  sim_step: 0.1
  policy_step: 0.5
  horizon: 20
splits:
  train: {}
  busy:
    traffic: {vehicles: 14}
  long:
    timing: {horizon: 40}
