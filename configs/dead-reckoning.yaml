# Dead reckoning through the same loop as SLAM: one particle, no motion noise, no weighting, so its
# trajectory, map and metrics compare directly with a filter run's (tools/eval_slam.py). The map
# keeps default.yaml's 0.1 m grid, so that the two maps compare cell for cell.
extends: default
particles: 1
motion:      {params: {sigma_v: 0.0, sigma_w: 0.0}}
observation: {name: none}
resampler:   {name: none}
# texture cells: those of the map
texture:     {params: {resolution: null}}
