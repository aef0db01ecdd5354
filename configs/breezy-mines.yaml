# BreezySLAM's Mines ParisTech rover log (exp1.dat): wheel encoders + a Hokuyo URG-04LX, 756 scans,
# 75 s, ~46 m with a loop; no FOG and no reference trajectory.
#   pfslam run breezy-mines       (from the repository root, the shared data beside the checkout;
#                                  elsewhere --set dataset.params.path=/path/to/exp1.dat)
extends: default
dataset:     {name: breezy, params: {path: ../shared/data/breezyslam_mines/exp1.dat}}
# wheel-only yaw on a small rover: noise per metre driven (slip) besides the white noise
motion:      {params: {sigma_v: 0.05, sigma_w: 0.02, alpha_v: 0.05, alpha_w: 0.05, use_fog: false}}
# a yaw search of +-3 deg takes up what the wheels lose in heading between scans
observation: {params: {search_yaw_deg: 3.0, yaw_steps: 7, refine_min_gain: 20}}
mapper:      {params: {resolution: 0.05}}
texture:     {params: {resolution: null}}     # no camera; texture cells: those of the map
# URG-04LX: 5.6 m at most; a 2D scanner, so no ground band
scan:        {min_range: 0.1, max_range: 5.6, z_min: null, z_max: null}
