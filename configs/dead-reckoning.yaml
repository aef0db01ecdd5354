# Dead reckoning through the same loop as SLAM: one particle, no motion noise, no weighting.
# Its results (trajectory, map, metrics) are directly comparable with a filter run's.
seed: 0
particles: 1
dataset:     {name: sim, params: {preset: city-loop, noise: kaist}}
motion:      {name: diffdrive-fog, params: {sigma_v: 0.0, sigma_w: 0.0}}
observation: {name: none}
resampler:   {name: none}
mapper:      {name: logodds}
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
