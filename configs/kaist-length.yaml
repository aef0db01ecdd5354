# Benchmark: the simulator's kaist-length preset (~19 min of driving, ~116k lidar scans, like the
# real KAIST log) with the default filter at full rate. `python tools/bench.py --end-to-end kaist-length`.
seed: 0
particles: 100
update_every: 1
dataset:     {name: sim, params: {preset: kaist-length, noise: kaist}}
# Motion noise matched to a navigation-grade FOG + 4096-tick encoders: larger values let the
# particles wander in directions the lidar cannot observe at the map's resolution, and the map,
# built from the best particle, follows them (measured in tools/eval_slam.py).
motion:      {name: diffdrive-fog, params: {sigma_v: 0.001, sigma_w: 0.00001}}  # as default.yaml
# 0.25 m cells and a gain of 20 (default.yaml's settings before it went to 0.1 m / 40): on this
# drive ATE 0.441 m, against 0.461 m with default.yaml's and 0.603 m of dead reckoning (README)
observation: {name: correlation, params: {search_xy: 4, temperature: 5.0, refine_min_gain: 20}}
resampler:   {name: systematic, params: {neff_threshold: 0.5}}
mapper:      {name: logodds, params: {resolution: 0.25}}
stereo:      {name: sgbm}
texture:     {name: ground-painter}
# the KAIST lidar is rolled 142 deg: its beams sweep up and forward; ground hits lie below 0.5 m
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
