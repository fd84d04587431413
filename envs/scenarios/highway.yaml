# Dense four-lane motorway: 50 vehicles, 8 of them agents. The worked example in README.md.
name: highway
version: 1
description: Dense four-lane highway, lane changes and car following (highway-env)
backend: highway
road:
  type: highway
  lanes: 4
  speed_limit: 30
traffic:
  vehicles: 42            # background vehicles (IDM + MOBIL, driver types below)
  density: 1.5
  drivers:
    - {name: normal, share: 0.6, params: {target_speed: 25, time_gap: 1.5}}
    - {name: aggressive, share: 0.2, params: {target_speed: 30, time_gap: 0.8, min_gap: 3, politeness: 0.0}}
    - {name: timid, share: 0.2, params: {target_speed: 21, time_gap: 2.2, min_gap: 7, politeness: 0.5}}
controlled:
  count: 8
expert:
  target_speed: 27
  time_gap: 1.2
  politeness: 0.1
  lane_change_threshold: 0.2
observation:
  neighbours: 6
  radius: 80
  lane_neighbours: true   # leader and follower per lane: what MOBIL acts on (scenarios README)
action:
  mode: accel_lane
  accel_bins: 10
  accel_range: [-6, 3]
timing:
  sim_step: 0.1
  policy_step: 0.5
  horizon: 40
splits:
  train: {}
  dense:                  # shift: more and closer traffic
    traffic: {vehicles: 60, density: 2.5}
  aggressive:             # shift: a different background population
    traffic:
      drivers:
        - {name: aggressive, share: 0.7, params: {target_speed: 32, time_gap: 0.7, min_gap: 2.5, politeness: 0.0}}
        - {name: normal, share: 0.3, params: {target_speed: 25, time_gap: 1.5}}
  long:                   # shift: twice the horizon
    timing: {horizon: 80}
