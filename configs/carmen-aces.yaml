# ACES building, UT Austin: 440 scans x 180 beams, 323 m of corridors with loops.
# A Radish/Freiburg GMapping-corrected CARMEN log: the FLASER poses are the reference trajectory
# (a SLAM estimate, not ground truth); the filter runs on the raw wheel odometry, which the
# carmen dataset reconstructs from the log's re-anchored ODOM lines (odometry: raw).
#   pfslam run configs/carmen-aces.yaml
# The data path is relative to the repository root (the shared data sits beside the checkout);
# elsewhere:  --set dataset.params.path=/path/to/aces-corrected.log.gz
# Drift test (the odometry corruption protocol of pfslam.plugins.datasets.odometry_noise):
#   --set 'dataset.params.odometry_noise={}'      (defaults: 2 % scale, 0.2 deg/m yaw drift, noise)
seed: 0
particles: 100
update_every: 1
dataset:
  name: carmen
  params:
    path: ../shared/data/carmen_radish_corrected/aces-corrected.log.gz
    odometry: raw
motion:
  name: odometry
  params: {alpha1: 0.05, alpha2: 0.01, alpha3: 0.01, alpha4: 0.01}
observation:
  name: correlation
  params: {search_xy: 4, search_yaw_deg: 4.0, yaw_steps: 9, temperature: 5.0}
resampler: {name: systematic, params: {neff_threshold: 0.5}}
mapper: {name: logodds, params: {resolution: 0.05}}
# A 2D SICK scanner: no ground to filter (z_min/z_max null); max-range readings are no returns.
scan: {min_range: 0.1, max_range: 30.0, z_min: null, z_max: null, free_range: 0.0}
output: {dir: runs}
