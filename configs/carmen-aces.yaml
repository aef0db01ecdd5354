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
# Sub-cell scan matching: a whole-cell correlation search (+-0.2 m, +-4 deg) moves each particle,
# then Gauss-Newton on the likelihood field refines it; each particle scores the endpoints known
# under its own pose (after this odometry the particles are metres apart: few are common). With the corrupted odometry, N = 30,
# seeds 0-5: fr079 0.08 m on every seed (correlation alone: 0.35-1.15), aces 0.58-3.07 m (1.6-12),
# intel 0.16-0.85 m and one failed run of 8.4 m (0.40-2.32); tools/eval_carmen.py, README.
observation:
  name: likelihood-field
  params: {coarse_search_xy: 4, coarse_search_yaw_deg: 4.0, coarse_yaw_steps: 9, sigma: 0.1,
           prior_xy: 0.01, prior_yaw_deg: 0.1, temperature: 5.0, endpoints: own}
resampler: {name: systematic, params: {neff_threshold: 0.5}}
mapper: {name: logodds, params: {resolution: 0.05}}
# A 2D SICK scanner: no ground to filter (z_min/z_max null); max-range readings are no returns.
scan: {min_range: 0.1, max_range: 30.0, z_min: null, z_max: null, free_range: 0.0}
output: {dir: runs}
