# Every CARMEN log (a 2D SICK-class scanner on a wheeled robot): what `pfslam run --data LOG`
# uses; chosen on the training logs only (docs/evaluation.md). The filter runs on the raw odometry.
#   pfslam run --data LOG.log.gz --set 'dataset.params.odometry_noise={}'   # corrupted odometry
extends: default
map_pose: mean   # the best particle changes from scan to scan; the weighted mean does not jump
dataset:
  name: carmen
  params: {path: ../shared/data/carmen_radish_corrected/intel-corrected.log.gz, odometry: raw}
# alpha2 0.001: 1.8 deg (1 sigma) of yaw noise over a 0.7 m step; more spreads particles onto wrong walls
motion: {name: odometry, params: {alpha1: 0.05, alpha2: 0.001, alpha3: 0.01, alpha4: 0.01}}
# A whole-cell search (+-0.2 m; +-6 deg: raw odometry can lose 4 deg on one scan in five) moves a
# particle only for a gain of 3 hits (less is corridor noise); then 10 Gauss-Newton steps on a
# field recomputed every scan, damped by 0.1 m and 1 deg (the search took the large yaw errors out).
observation:
  name: likelihood-field
  params: {coarse_search_xy: 4, coarse_search_yaw_deg: 6.0, coarse_yaw_steps: 13, sigma: 0.1,
           prior_xy: 0.1, prior_yaw_deg: 1.0, iterations: 10, temperature: 10.0, endpoints: own,
           refresh_every: 1, coarse_min_gain: 3}
# (the degeneracy test, degenerate_ratio / degenerate_min_endpoints, stays off: indoors even a
# corridor's scan constrains the pose along it better than corrupted odometry does; evaluation.md)
# l_free -0.1: a wall cell stays occupied until 9 beams passed it, so grazing beams keep walls whole
mapper: {params: {resolution: 0.05, l_free: -0.1}}
# no camera (texture cells: the map's); a 2D SICK scanner: no ground band, max range 30 m
texture: {params: {resolution: null}}
scan: {min_range: 0.1, max_range: 30.0, z_min: null, z_max: null}
