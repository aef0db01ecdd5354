# The simulator's consumer-grade sensors (noise: consumer: unequal wheel scales, wheel-base error,
# gyro bias and scale, slip bursts, lidar mounting error, drawn per seed) on the validation seeds
# 100-103, tiny (10 s, ~60 m with one turn) and city-loop (~1 km with a loop) presets, with the KAIST-class default.yaml and with
# sim-degraded.yaml; dead reckoning beside each. Unaligned ATE: every run starts at the true first
# pose. 2 x 2 x 4 = 16 cells (+ 8 dead-reckoning runs).
#   pfslam sweep tools/sweeps/sim-consumer.yaml --workers 2
name: sim-consumer
configs: [default, sim-degraded]
datasets:
  - dataset: {name: sim, params: {preset: [tiny, city-loop], noise: consumer, seed: [100, 101, 102, 103]}}
set: {output.map_png: false}
seeds: [0]
metric: ate_rmse
