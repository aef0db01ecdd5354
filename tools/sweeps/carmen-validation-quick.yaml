# A quick view of the validation matrix (carmen-validation.yaml) for a shared 2-core machine: the
# five validation CARMEN logs with configs/carmen.yaml, raw odometry corrupted by the default
# protocol with corruption seed 0, N = 30, filter seed 0: 5 cells (+ dead reckoning on each).
#   pfslam sweep tools/sweeps/carmen-validation-quick.yaml --workers 2
name: carmen-validation-quick
configs: [carmen]
datasets:
  - {label: csail, path: ../../../shared/data/carmen_radish_corrected/csail-corrected.log.gz}
  - {label: belgioioso, path: ../../../shared/data/carmen_radish_corrected/belgioioso-corrected.log.gz}
  - {label: orebro, path: ../../../shared/data/carmen_radish_corrected/orebro-corrected.log.gz}
  - {label: freiburg-campus, path: ../../../shared/data/carmen_radish_corrected/freiburg-campus-corrected.log.gz}
  - {label: infinite-corridor, path: ../../../shared/data/carmen_radish_corrected/infinite-corridor-corrected.log.gz}
set: {particles: 30, output.map_png: false}
seeds: [0]
corruption: {seeds: [0]}
metric: ate_aligned_rmse
