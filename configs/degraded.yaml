# Consumer-grade sensors: MEMS gyro (bias tens of deg/h, scale error ~0.5 %), uncalibrated wheels
# (~1.5 % each), slip bursts, a lidar bracket fitted by eye. sim-degraded's filter: each particle
# learns its wheel scale and gyro bias from the matcher's corrections; here a correction over 5 cm
# or 0.2 deg (a snap back, a wrong match) teaches nothing, and the estimates stay within 3 % and
# 100 deg/h. A lidar mounted off its calibrated yaw would turn the first map, and with it the whole
# path, about the start; the run first estimates that yaw over 100 m (pfslam.mount: the scans then
# place the vehicle travelling sideways to its heading) and maps with the corrected extrinsic.
extends: sim-degraded
dataset:     {params: {noise: consumer}}
scan:        {mount_yaw_warmup: 100.0}
motion:
  params: {adapt_gate_m: 0.05, adapt_gate_deg: 0.2, scale_max_error: 0.03, gyro_bias_max: 5.0e-4}
