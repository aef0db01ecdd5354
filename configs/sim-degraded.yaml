# The simulator with degraded sensors: an automotive MEMS gyro (bias ~30 deg/h) and wheels with
# ~1 % diameter error and slip. Dead reckoning drifts by metres; the filter must fix the pose.
seed: 0
particles: 100
dataset:     {name: sim, params: {preset: city-loop, noise: degraded}}
motion:      {name: diffdrive-fog, params: {sigma_v: 0.005, sigma_w: 0.0005}}
observation: {name: correlation, params: {search_xy: 4, temperature: 5.0, refine_min_gain: 20}}
resampler:   {name: systematic, params: {neff_threshold: 0.5}}
mapper:      {name: logodds, params: {resolution: 0.25}}
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
