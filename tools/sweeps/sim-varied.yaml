# The simulator's varied worlds (world: varied: a roundabout, a diagonal avenue, dead ends and a
# street between an open field and a plain wall, drawn per seed; one ~0.8 km loop through all of
# them) on validation seeds 100-103, for the KAIST-class sensors with default.yaml and the
# consumer-grade ones (noise: consumer) with degraded.yaml. No stereo: SLAM only. Unaligned
# ATE: the filter and dead reckoning start at the true first pose. 2 x 4 = 8 cells.
#   pfslam sweep tools/sweeps/sim-varied.yaml --workers 2
name: sim-varied
datasets:
  - dataset: {name: sim, params: {preset: city-loop, world: varied, noise: kaist,
                                  stereo_rate_hz: 0.0, seed: [100, 101, 102, 103]}}
    configs: [default]
  - dataset: {name: sim, params: {preset: city-loop, world: varied, noise: consumer,
                                  stereo_rate_hz: 0.0, seed: [100, 101, 102, 103]}}
    configs: [degraded]
set: {output.map_png: false}
seeds: [0]
metric: ate_rmse
