# Rao-Blackwellized particle filter (GMapping's method) on a CARMEN log: a log-odds map per
# particle on shared copy-on-write tiles, each particle scan-matched against its own map before it
# is weighted (the correlation search as the proposal), resampling on N_eff. trajectory.tum is the
# best particle's whole path (its ancestry); trajectory_online.tum the estimate scan by scan.
#   pfslam run rbpf                                  (the Intel log, as configs/carmen.yaml)
#   pfslam run rbpf --data LOG.gz --set 'dataset.params.odometry_noise={}'
extends: carmen
particles: 30
map_pose: best
# the scan-matched proposal: a whole-cell (0.05 m) x ±0.2 m, ±6 deg (1 deg steps) search in the
# particle's own map; the particle moves to its best offset for a gain of one hit; subcell then
# refines that pose by 10 Gauss-Newton steps on the likelihood field (sigma 0.1 m) of its own map
# (the mapper's per-tile fields), on the endpoints that fall on cells it has observed, damped by
# 0.1 m and 1 deg, and weights it by the field score there (temperature 20: a particle 20 hits
# better gets e x the weight; 10 let one particle take over before aces' loops close)
observation:
  name: correlation
  params: {search_xy: 4, search_yaw_deg: 6.0, yaw_steps: 13, refine_min_gain: 1, temperature: 20.0,
           subcell: true, subcell_known: true}
mapper: {name: rbpf, params: {resolution: 0.05, l_free: -0.1, tile_size: 32}}
