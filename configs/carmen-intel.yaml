# Intel Research Lab, Seattle: 910 scans x 180 beams, 500 m with long loops. A Radish/Freiburg
# GMapping-corrected CARMEN log: its FLASER poses are the reference trajectory (a SLAM estimate,
# not ground truth); the filter runs on the raw wheel odometry. Paths are relative to the
# repository root (else --set dataset.params.path=FILE); corrupted odometry, docs/evaluation.md:
#   pfslam run carmen-intel --set 'dataset.params.odometry_noise={}'
extends: default
map_pose: mean   # the best particle changes from scan to scan; the weighted mean does not jump
dataset:
  name: carmen
  params: {path: ../shared/data/carmen_radish_corrected/intel-corrected.log.gz, odometry: raw}
# alpha2 0.001: 1.8 deg (1 sigma) of yaw noise over a 0.7 m step; more spreads particles onto wrong walls
motion: {name: odometry, params: {alpha1: 0.05, alpha2: 0.001, alpha3: 0.01, alpha4: 0.01}}
# A whole-cell search (+-0.2 m; +-6 deg, as this odometry loses over 4 deg on one scan in five)
# moves a particle only for a gain of 3 hits (less is corridor noise); then 10 Gauss-Newton steps
# on a field recomputed every scan, with a 3 deg yaw damping (about this odometry's yaw error per scan).
observation:
  name: likelihood-field
  params: {coarse_search_xy: 4, coarse_search_yaw_deg: 6.0, coarse_yaw_steps: 13, sigma: 0.1,
           prior_xy: 0.1, prior_yaw_deg: 3.0, iterations: 10, temperature: 10.0, endpoints: own,
           refresh_every: 1, coarse_min_gain: 3}
# l_free -0.1: a wall cell stays occupied until 9 beams passed it, so grazing beams keep walls whole
mapper: {params: {resolution: 0.05, l_free: -0.1}}
# no camera (texture cells: the map's); a 2D SICK scanner: no ground band, max range 30 m
texture: {params: {resolution: null}}
scan: {min_range: 0.1, max_range: 30.0, z_min: null, z_max: null}
