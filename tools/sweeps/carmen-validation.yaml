# The validation matrix: CARMEN logs no config was tuned on, all run with configs/carmen.yaml
# (what `pfslam run --data LOG` starts a CARMEN log from), raw odometry corrupted by the default
# protocol (corruption seeds 0-2), N = 30 and 100, filter seeds 0-3: 5 x 2 x 3 x 4 = 120 cells.
#   pfslam sweep tools/sweeps/carmen-validation.yaml
name: carmen-validation
configs: [carmen]
datasets:
  - {label: csail, path: ../../../shared/data/carmen_radish_corrected/csail-corrected.log.gz}
  - {label: belgioioso, path: ../../../shared/data/carmen_radish_corrected/belgioioso-corrected.log.gz}
  - {label: infinite-corridor, path: ../../../shared/data/carmen_radish_corrected/infinite-corridor-corrected.log.gz}
  - {label: freiburg-campus, path: ../../../shared/data/carmen_radish_corrected/freiburg-campus-corrected.log.gz}
  - {label: orebro, path: ../../../shared/data/carmen_radish_corrected/orebro-corrected.log.gz}
set: {particles: [30, 100], output.map_png: false}
seeds: [0, 1, 2, 3]
corruption: {seeds: [0, 1, 2]}
metric: ate_aligned_rmse
