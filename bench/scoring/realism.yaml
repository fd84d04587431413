# Realism meta-metric configuration (WOSAC-style, Montali et al. 2023), read by
# bench.scoring.metrics.load_realism_config. Bump `version` whenever a range, bin count, the smoothing or a
# weight changes: realism numbers are only comparable between runs scored with the same version.
version: 1

# Additive (Laplace) pseudo-count added to every bin of the learner's histogram, so expert values
# in bins the learner never visited get a small non-zero probability instead of log(0). 0.1 is the
# pseudo-count of the WOSAC reference estimators.
smoothing: 0.1

# Per feature: value range [lo, hi] in SI units (values outside are clipped into the edge bins),
# number of equal-width bins, and weight in the meta-metric (a weighted mean; only the ratios of
# weights matter).
#
# Weights: the safety-relevant interaction features (distance to the vehicle ahead, time to
# collision, time headway) get twice the weight of the single-vehicle kinematics. They are where
# compounding error shows up in traffic (a policy that drifts tailgates or closes in too fast) and
# where an unrealistic policy is dangerous rather than merely unusual; WOSAC likewise weights its
# interactive features above the kinematic ones. Jerk gets half weight: it is a second difference
# of speed, the noisiest feature, and largely repeats what acceleration already measures.
features:
  speed:             {range: [0.0, 40.0],   bins: 40, weight: 1.0}  # [m/s], 1 m/s bins
  acceleration:      {range: [-8.0, 4.0],   bins: 24, weight: 1.0}  # [m/s^2], 0.5 m/s^2 bins
  jerk:              {range: [-20.0, 20.0], bins: 40, weight: 0.5}  # [m/s^3], 1 m/s^3 bins
  yaw_rate:          {range: [-1.0, 1.0],   bins: 40, weight: 1.0}  # [rad/s], 0.05 rad/s bins
  distance_ahead:    {range: [0.0, 150.0],  bins: 50, weight: 2.0}  # [m], 3 m bins
  time_to_collision: {range: [0.0, 20.0],   bins: 40, weight: 2.0}  # [s], 0.5 s bins
  time_headway:      {range: [0.0, 10.0],   bins: 40, weight: 2.0}  # [s], 0.25 s bins
  lane_offset:       {range: [-2.5, 2.5],   bins: 25, weight: 1.0}  # [m], 0.2 m bins
