# The simulator with degraded sensors: an automotive MEMS gyro (bias ~30 deg/h) and wheels with
# ~1 % diameter error and slip. Dead reckoning drifts by metres; the filter must fix the pose.
seed: 0
particles: 100
dataset:     {name: sim, params: {preset: city-loop, noise: degraded}}
# The motion noise describes these sensors' white noise. Their constant errors, a wheel scale
# (1 %) and a gyro bias (30 deg/h), are learned from the scan matcher's corrections: a share of
# each correction goes into the scale (over ~50 m) and the bias (over ~60 s). Before, each particle
# drew its own scale (sigma 0.01, walk 0.0005) and bias (1.5e-4 rad/s) and resampling kept those
# that agreed with the map; but the map is built from the particles' own mean, so it agrees with
# the mean's calibration, and selection let the scale wander (seed 3: 0.995 against the true 1.01).
# ATE over seeds 0-7, selection: 0.70 0.42 1.37 0.47 0.66 0.57 1.46 0.58 (mean 0.78);
# learned:                       0.84 0.66 1.37 0.53 0.49 0.52 0.53 0.70 (mean 0.70).
motion:
  name: diffdrive-fog
  params: {sigma_v: 0.005, sigma_w: 0.0005, scale_adapt_distance: 50.0, bias_adapt_time: 60.0}
# Sub-cell matching on the likelihood field, recomputed at every scan (with the earlier settings,
# refreshed every 10 the ATE over seeds 0-7 averaged 2.27 m, every 3: 2.08, every scan: 1.72).
# residual: surface measures each endpoint's distance along its surface normal, and scan.edge_jump
# below keeps the points on silhouettes and shadow edges out of the match: both stop a backward
# pull along the street that the map, built from the pulled pose, kept feeding (on perfect sensors
# this config drifted -0.8 m in 30 s on seed 0 without them, 0.1 m with them). Without that pull
# the damping toward the prediction can be weak enough for the scan to correct the pose. ATE mean
# over seeds 0-7 (tools/eval_slam.py --seeds 0 1 2 3 4 5 6 7 --profiles degraded):
#   point residual, no edge_jump, prior_xy 0.002 m / prior_yaw_deg 0.003: 1.72 m
#   surface + edge_jump, the same damping: 2.05;  prior 0.01 / 0.02: 1.02;  0.02 / 0.02: 0.78
#   0.05 / 0.02: worse on the three seeds run (0, 1, 4: 1.02, 0.99, 1.82)
observation:
  name: likelihood-field
  params: {prior_xy: 0.02, prior_yaw_deg: 0.02, refresh_every: 1, residual: surface}
# The map from the weighted mean pose: with particles spread along track by their scales, the
# best one changes from scan to scan, and the map would take each one's offset.
map_pose: mean
resampler:   {name: systematic, params: {neff_threshold: 0.5}}
mapper:      {name: logodds, params: {resolution: 0.25}}
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0, edge_jump: 0.1}
output:      {dir: runs}
# Loop closure after the run: the filter keeps the error it picks up along streets where the scan
# cannot fix the position; when the route comes back to its first street, pose-graph matches
# those scans against submaps of the first pass and spreads the misfit over the loop, and the map
# is rebuilt from the corrected poses (seed 2: ATE 1.37 -> 0.79 m; seeds 0-11: mean 0.64 -> 0.43;
# worse on seeds 6, 8 and 14: 0.53 -> 0.59, 0.40 -> 0.54, 0.94 -> 1.26; README).
loop_closure: {name: pose-graph}
