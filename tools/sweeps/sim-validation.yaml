# The simulator's validation matrix: the city loop, world seeds 100-109 (not the seeds 0-7
# that the configs' comments quote) per noise profile, each profile with the filter config made for
# its sensors (degraded: sim-degraded.yaml; kaist: default.yaml). Unaligned ATE: the filter and
# dead reckoning start at the true first pose. Dead reckoning maps with the cell's mapper, so its
# map precision / recall compare cell for cell (dr_map_* columns). 2 x 10 = 20 cells.
#   pfslam sweep tools/sweeps/sim-validation.yaml
name: sim-validation
datasets:
  - dataset: {name: sim, params: {preset: city-loop, noise: degraded,
                                  seed: [100, 101, 102, 103, 104, 105, 106, 107, 108, 109]}}
    configs: [sim-degraded]
  - dataset: {name: sim, params: {preset: city-loop, noise: kaist,
                                  seed: [100, 101, 102, 103, 104, 105, 106, 107, 108, 109]}}
    configs: [default]
set: {output.map_png: false}
seeds: [0]
metric: ate_rmse
