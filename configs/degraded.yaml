# Consumer-grade sensors: MEMS gyro (bias tens of deg/h, scale error ~0.5 %), uncalibrated wheels
# (~1.5 % each), slip bursts, a lidar bracket fitted by eye. sim-degraded's filter, plus each
# particle learns the errors it is not told from the matcher's corrections: wheel scale, gyro bias
# and the crab angle (travel direction vs the heading the scans fix: a lidar yawed off its
# calibration), with jumps over 5 cm / 0.2 deg ignored and the estimates bounded.
extends: sim-degraded
dataset:     {params: {noise: consumer}}
motion:
  params: {crab_adapt_distance: 50.0, crab_max_deg: 2.0, adapt_gate_m: 0.05, adapt_gate_deg: 0.2,
           scale_max_error: 0.03, gyro_bias_max: 5.0e-4}
