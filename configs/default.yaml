# The built-in default: the KAIST-format simulator's city-loop preset (about 1 km with a loop).
# `pfslam run` with no arguments uses this file; `pfslam config show` prints it with every default.
seed: 0
particles: 100
update_every: 1
dataset:     {name: sim, params: {preset: city-loop, noise: kaist}}
motion:      {name: diffdrive-fog}
observation: {name: correlation}
resampler:   {name: systematic, params: {neff_threshold: 0.5}}
mapper:      {name: logodds}
stereo:      {name: sgbm}
texture:     {name: ground-painter}
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
