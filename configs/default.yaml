# The built-in default: the KAIST-format simulator's city-loop preset (about 1 km with a loop),
# with the real KAIST sensor classes (navigation-grade FOG, calibrated wheel encoders).
# `pfslam run` with no arguments uses this file; `pfslam config show` prints it with every default.
seed: 0
particles: 100
update_every: 1
dataset:     {name: sim, params: {preset: city-loop, noise: kaist}}
# Motion noise matched to the sensors: the FOG's angle random walk is 0.012 deg/sqrt(h)
# (3.5e-6 rad/sqrt(s)) and its bias ~1 deg/h, so sigma_w = 1e-5 rad/sqrt(s) covers both over the
# seconds between corrections; the wheels (4096 ticks, 0.1 % slip) get sigma_v = 1 mm/sqrt(s).
# Larger values let the particles wander in directions the lidar cannot observe at the map's
# resolution (yaw below ~0.5 deg, position below a cell), and the map, built from the best
# particle, follows them: with 0.005 / 0.0005 the ATE on seed 3 was 2.7 m against 0.17 m of dead
# reckoning, the yaw error 0.46 deg (tools/eval_slam.py). For other sensors, see the motion
# model's documentation (`pfslam config defaults motion diffdrive-fog`) and configs/sim-degraded.yaml.
motion:      {name: diffdrive-fog, params: {sigma_v: 0.001, sigma_w: 0.00001}}
# A 0.1 m grid, and a particle moves by a whole cell only for a gain of 40 hits. These sensors
# keep dead reckoning within about a 0.25 m cell over the 1 km loop, so on a 0.25 m grid the scan
# scores could not tell the particles apart and the map was no better than dead reckoning's
# (precision 0.836 / 0.864 against 0.841 / 0.877 on seeds 1 / 3). On 0.1 m cells they can; but a
# whole-cell move is then a 0.1 m jump, more than these sensors drift in a minute (with a gain of
# 20, seed 0: ATE 0.31 m against 0.19 m of dead reckoning). With 40, no particle moves on the
# city loop (the same results as refine: false, seeds 0-7), and on the 7.5 km kaist-length drive,
# where dead reckoning drifts to 0.60 m, the moves take the ATE to 0.46 m (weighting only: 0.55).
# tools/eval_slam.py --profiles kaist, seeds 0-7, dead reckoning on the same 0.1 m grid: README.
observation: {name: correlation, params: {search_xy: 4, temperature: 5.0, refine_min_gain: 40}}
resampler:   {name: systematic, params: {neff_threshold: 0.5}}
mapper:      {name: logodds, params: {resolution: 0.1}}
stereo:      {name: sgbm}
# the ground texture keeps 0.25 m cells: the stereo points are too sparse for 0.1 m ones beyond a
# few metres (on the map's 0.1 m grid 51.5 % of the ground in view got painted, against 71 %)
texture:     {name: ground-painter, params: {resolution: 0.25}}
# the KAIST lidar is rolled 142 deg: its beams sweep up and forward; ground hits lie below 0.5 m
scan:        {min_range: 1.0, z_min: 0.5, z_max: 30.0}
output:      {dir: runs}
