# The consumer-grade sensors (noise: consumer: unequal wheel scales, wheel-base error, gyro bias and
# scale, slip bursts, lidar mounting error, drawn per seed) on the validation drives: world seeds
# 100-109 of the varied worlds (world: varied: a roundabout, a diagonal avenue, dead ends, a street
# between an open field and a plain wall; one ~0.8 km loop), none of which any config was tuned
# on, with degraded.yaml, the config for "MEMS gyro, uncalibrated wheels". No stereo: SLAM only.
# Unaligned ATE: the filter and dead reckoning start at the true first pose. 10 cells.
#   pfslam sweep tools/sweeps/sim-consumer-validation.yaml --workers 2
name: sim-consumer-validation
configs: [degraded]
datasets:
  - dataset: {name: sim, params: {preset: city-loop, world: varied, noise: consumer,
                                  stereo_rate_hz: 0.0,
                                  seed: [100, 101, 102, 103, 104, 105, 106, 107, 108, 109]}}
set: {output.map_png: false}
seeds: [0]
metric: ate_rmse
