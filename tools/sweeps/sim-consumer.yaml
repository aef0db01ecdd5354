# The simulator's consumer-grade sensors (noise: consumer: unequal wheel scales, wheel-base error,
# gyro bias and scale, slip bursts, lidar mounting error, drawn per seed) on validation seeds, with
# the KAIST-class default.yaml and with degraded.yaml (their config); dead reckoning beside each. Unaligned
# ATE: every run starts at the true first pose. tiny (10 s, ~60 m with one turn), seeds 100-103;
# city-loop (~1 km with a loop; no stereo: SLAM only), seeds 100-101. 2 x 6 = 12 cells.
#   pfslam sweep tools/sweeps/sim-consumer.yaml --workers 2
name: sim-consumer
configs: [default, degraded]
datasets:
  - dataset: {name: sim, params: {preset: tiny, noise: consumer, seed: [100, 101, 102, 103]}}
  - dataset: {name: sim, params: {preset: city-loop, noise: consumer, stereo_rate_hz: 0.0,
                                  seed: [100, 101]}}
set: {output.map_png: false}
seeds: [0]
metric: ate_rmse
