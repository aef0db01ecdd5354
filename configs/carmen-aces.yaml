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
  # alpha2 is the yaw variance per squared metre: 0.001 is 1.8 deg (1 sigma) of yaw noise over a
  # 0.7 m step. The raw odometry's yaw error per scan (median / 90th percentile, against the
  # corrected poses: intel 2.6 / 5.6 deg, aces 0.7 / 4.0, fr079 0.7 / 2.7) is larger on intel; the
  # correlation search below takes it up. Ten times that alpha2 (6 deg) spreads the particles over
  # tens of degrees between scans, and some of them then match a wrong wall (aces: jumps of the
  # best pose by 20-40 deg).
  params: {alpha1: 0.05, alpha2: 0.001, alpha3: 0.01, alpha4: 0.01}
# Sub-cell scan matching: a whole-cell correlation search (+-0.2 m, +-4 deg) moves each particle,
# then Gauss-Newton on the likelihood field refines it (10 steps, a weak damping: every particle
# converges to the scan's best fit, so the best particle is no longer just the one whose sampled
# yaw happened to be closest). The field is recomputed at every scan (refresh_every 1): these
# logs keep ~0.5-0.7 m between scans, so a field even a few scans old lacks the walls just
# mapped. Each particle scores the endpoints known under its own pose; temperature 10 keeps more
# of them alive than 5. Corrupted odometry, ATE (m): tools/eval_carmen.py and the README.
# The search moves a particle only for a gain of 3 hits or more over its own pose: along a
# corridor every offset scores about the same, and a gain of 1 or 2 is noise that slid the
# particles by up to the window's 0.2 m per scan (aces seed 0: 2.3 m off for 30 scans).
# The damping's yaw is 3 deg, weaker than this robot's yaw error per scan (0.7 deg median), so
# the scan decides the heading. Corrupted odometry, corruption seed 0, seeds 0-11, median / worst
# ATE at N = 30 and 100: 0.185 / 1.92 and 0.249 / 1.82 m with 1 deg; 0.173 / 0.72 and 0.197 / 0.35
# with 3; 0.242 / 0.31 and 0.200 / 1.26 with 0.5. Intel's l_free -0.1 was worse here (with 3
# deg: 0.283 and 0.294 median; with 1 deg: 0.185 and 0.314). The log's own odometry (no
# corruption; 0.3 deg/m of yaw drift against 0.5) does better with 1 deg: N = 30, seeds 0-11,
# median 0.18 m against 0.26 with 3 (--set observation.params.prior_yaw_deg=1).
observation:
  name: likelihood-field
  params: {coarse_search_xy: 4, coarse_search_yaw_deg: 4.0, coarse_yaw_steps: 9, sigma: 0.1,
           prior_xy: 0.1, prior_yaw_deg: 3.0, iterations: 10, temperature: 10.0, endpoints: own,
           refresh_every: 1, coarse_min_gain: 3}
# The map (and the trajectory) from the weighted mean pose: the most likely particle changes
# from scan to scan, and with more particles it is more often one whose score is high by
# chance (aces, N = 100, seeds 0-2: 0.63, 0.72, 2.94 m with the best particle).
map_pose: mean
resampler: {name: systematic, params: {neff_threshold: 0.5}}
mapper: {name: logodds, params: {resolution: 0.05}}
# A 2D SICK scanner: no ground to filter (z_min/z_max null); max-range readings are no returns.
scan: {min_range: 0.1, max_range: 30.0, z_min: null, z_max: null, free_range: 0.0}
output: {dir: runs}
