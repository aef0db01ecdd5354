# The built-in default, used by `pfslam run` with no config: the KAIST-format simulator's city-loop
# (about 1 km with a loop) with the real KAIST sensor classes (navigation-grade FOG, calibrated
# 4096-tick wheel encoders). `pfslam config show` prints it with every default filled in.
seed: 0
particles: 100
update_every: 1
dataset:     {name: sim, params: {preset: city-loop, noise: kaist}}
# Motion noise matched to these sensors (FOG: angle random walk 3.5e-6 rad/sqrt(s), bias ~1 deg/h;
# wheels: 0.1 % slip). More noise lets the particles wander in directions the lidar cannot observe.
motion:      {name: diffdrive-fog, params: {sigma_v: 0.001, sigma_w: 0.00001}}
# 0.1 m cells let the scan scores tell the particles apart; a whole-cell move is more than these
# sensors drift in a minute, so a particle moves only for a gain of 40 hits over its own pose.
observation: {name: correlation, params: {search_xy: 4, temperature: 5.0, refine_min_gain: 40}}
resampler:   {name: systematic, params: {neff_threshold: 0.5}}
mapper:      {name: logodds, params: {resolution: 0.1}}
stereo:      {name: sgbm}
# the stereo ground points are too sparse beyond a few metres for texture cells of 0.1 m
texture:     {name: ground-painter, params: {resolution: 0.25}}
# the KAIST lidar is rolled 142 deg: its beams sweep up and forward; ground hits lie below 0.5 m
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
