# The training set for the consumer-grade sensors (noise: consumer), the only simulator drives a
# motion-model setting for them may be chosen on: the city loop (~1 km with a loop; no stereo:
# SLAM only) of the default world, seeds 0-3, with default.yaml and degraded.yaml beside dead
# reckoning. Unaligned ATE: the filter and dead reckoning start at the true first pose.
# 2 x 4 = 8 cells.
#   pfslam sweep tools/sweeps/sim-consumer-train.yaml --workers 2
name: sim-consumer-train
configs: [default, degraded]
datasets:
  - dataset: {name: sim, params: {preset: city-loop, noise: consumer, stereo_rate_hz: 0.0,
                                  seed: [0, 1, 2, 3]}}
set: {output.map_png: false}
seeds: [0]
metric: ate_rmse
