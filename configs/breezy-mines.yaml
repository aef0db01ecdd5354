# BreezySLAM's Mines ParisTech rover log (exp1.dat): wheel encoders + a Hokuyo URG-04LX, 756 scans,
# 75 s, ~46 m with a loop. No FOG: diffdrive-fog takes the yaw from the wheels. No reference.
#   pfslam run configs/breezy-mines.yaml
# The data path is relative to the repository root; elsewhere:
#   --set dataset.params.path=/path/to/exp1.dat
seed: 0
particles: 100
update_every: 1
dataset:
  name: breezy
  params:
    path: ../shared/data/breezyslam_mines/exp1.dat
motion:
  name: diffdrive-fog
  # wheel-only yaw on a small rover: noise per metre driven (slip) besides the white noise
  params: {sigma_v: 0.05, sigma_w: 0.02, alpha_v: 0.05, alpha_w: 0.05, use_fog: false}
observation:
  name: correlation
  params: {search_xy: 4, search_yaw_deg: 3.0, yaw_steps: 7, temperature: 5.0, refine_min_gain: 20}
resampler: {name: systematic, params: {neff_threshold: 0.5}}
mapper: {name: logodds, params: {resolution: 0.05}}
# URG-04LX: 5.6 m at most; readings of 0 are no returns and are not traced as free space.
scan: {min_range: 0.1, max_range: 5.6, z_min: null, z_max: null, free_range: 0.0}
output: {dir: runs}
