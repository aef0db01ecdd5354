# The simulator with degraded sensors: an automotive MEMS gyro (bias ~30 deg/h) and wheels with
# ~1 % diameter error and slip. Dead reckoning drifts by metres; the filter must fix the pose.
extends: default
map_pose: mean        # particles spread along track; the best one changes from scan to scan
dataset:     {params: {noise: degraded}}
# Motion noise for these sensors' white noise; their constant errors (wheel scale, gyro bias) are
# learned from the scan matcher's corrections, over ~50 m and ~60 s.
motion:
  params: {sigma_v: 0.005, sigma_w: 0.0005, scale_adapt_distance: 50.0, bias_adapt_time: 60.0}
# Sub-cell matching on a field recomputed at every scan. The surface residual and scan.edge_jump
# (silhouette and shadow-edge points left out of the match) stop a backward pull along the street
# that the map would keep feeding; without it the damping can be weak enough for the scan to correct.
observation:
  name: likelihood-field
  params: {prior_xy: 0.02, prior_yaw_deg: 0.02, refresh_every: 1, residual: surface}
mapper:      {params: {resolution: 0.25}}
texture:     {params: {resolution: null}}      # texture cells: those of the map
scan:        {edge_jump: 0.1}
# Loop closure after the run: matches the returning scans against submaps of the first pass.
loop_closure: {name: pose-graph}
