# Dead reckoning through the same loop as SLAM: one particle, no motion noise, no weighting.
# Its results (trajectory, map, metrics) are directly comparable with a filter run's.
seed: 0
particles: 1
dataset:     {name: sim, params: {preset: city-loop, noise: kaist}}
motion:      {name: diffdrive-fog, params: {sigma_v: 0.0, sigma_w: 0.0}}
observation: {name: none}
resampler:   {name: none}
# on default.yaml's 0.1 m grid, so that the two maps compare cell for cell (for sim-degraded.yaml's
# 0.25 m: --set mapper.params.resolution=0.25; tools/eval_slam.py does this itself)
mapper:      {name: logodds, params: {resolution: 0.1}}
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
