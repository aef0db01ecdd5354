# Consumer-grade sensors: MEMS gyro (bias tens of deg/h, scale error ~0.5 %), uncalibrated wheels
# (~1.5 % each), slip bursts, a lidar bracket fitted by eye. sim-degraded's filter: each particle
# learns its wheel scale and gyro bias from the matcher's corrections; here a correction over 5 cm
# or 0.2 deg (a snap back, a wrong match) teaches nothing, and the estimates stay within 3 % and
# 100 deg/h. The crab angle (crab_adapt_distance) is not learned: a lidar's mounting yaw turns the
# first map with the scans, and a crab learned later only pulls the path away from that map.
extends: sim-degraded
dataset:     {params: {noise: consumer}}
motion:
  params: {adapt_gate_m: 0.05, adapt_gate_deg: 0.2, scale_max_error: 0.03, gyro_bias_max: 5.0e-4}
