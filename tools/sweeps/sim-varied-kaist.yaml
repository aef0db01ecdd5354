# The KAIST-class sensors on the rest of the varied-world validation seeds (104-109; 100-103 are in
# sim-varied.yaml) with default.yaml: the check that the filter is never worse than dead reckoning
# by more than half a cell. No stereo: SLAM only. Unaligned ATE. 6 cells.
#   pfslam sweep tools/sweeps/sim-varied-kaist.yaml --workers 1
name: sim-varied-kaist
datasets:
  - dataset: {name: sim, params: {preset: city-loop, world: varied, noise: kaist,
                                  stereo_rate_hz: 0.0, seed: [104, 105, 106, 107, 108, 109]}}
    configs: [default]
set: {output.map_png: false}
seeds: [0]
metric: ate_rmse
