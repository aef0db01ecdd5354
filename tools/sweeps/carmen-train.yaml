# The training matrix: the three CARMEN logs configs may be tuned on, with configs/carmen.yaml
# (the one config of every CARMEN log), on raw odometry corrupted by the protocol of
# pfslam.plugins.datasets.odometry_noise (defaults; corruption seeds 0-2), at N = 30 and 100,
# filter seeds 0-3: 3 logs x 2 x 3 x 4 = 72 cells.
#   pfslam sweep tools/sweeps/carmen-train.yaml [--workers N | --scheduler tcp://HOST:PORT]
# The data paths are relative to this file: the shared data beside the checkout (as in configs/).
name: carmen-train
configs: [carmen]
datasets:
  - {label: intel, path: ../../../shared/data/carmen_radish_corrected/intel-corrected.log.gz}
  - {label: aces, path: ../../../shared/data/carmen_radish_corrected/aces-corrected.log.gz}
  - {label: fr079, path: ../../../shared/data/carmen_radish_corrected/freiburg-079-corrected.log.gz}
set: {particles: [30, 100], output.map_png: false}
seeds: [0, 1, 2, 3]
corruption: {seeds: [0, 1, 2]}
metric: ate_aligned_rmse
