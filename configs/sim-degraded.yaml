# The simulator with degraded sensors: an automotive MEMS gyro (bias ~30 deg/h) and wheels with
# ~1 % diameter error and slip. Dead reckoning drifts by metres; the filter must fix the pose.
seed: 0
particles: 100
dataset:     {name: sim, params: {preset: city-loop, noise: degraded}}
# The motion noise describes these sensors: white noise plus, per particle, a wheel scale (1 %)
# and a gyro bias (1.5e-4 rad/s = 30 deg/h) that resampling calibrates against the map.
motion:
  name: diffdrive-fog
  params: {sigma_v: 0.005, sigma_w: 0.0005, scale_sigma: 0.01, scale_walk: 0.0005,
           gyro_bias_sigma: 0.00015}
# Sub-cell matching: the scale is only seen through along-track offsets far below a cell.
# The field recomputed at every scan: refreshed every 10 (the default), the ATE over seeds 0-7
# averaged 2.27 m, every 3: 2.08 m, every scan: 1.72 m (at 2.5x the time of a run).
observation: {name: likelihood-field, params: {prior_xy: 0.002, prior_yaw_deg: 0.003, refresh_every: 1}}
# The map from the weighted mean pose: with particles spread along track by their scales, the
# best one changes from scan to scan, and the map would take each one's offset.
map_pose: mean
resampler:   {name: systematic, params: {neff_threshold: 0.5}}
mapper:      {name: logodds, params: {resolution: 0.25}}
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
