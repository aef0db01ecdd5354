# The Rao-Blackwellized filter (configs/rbpf.yaml) on the CARMEN logs of issue 22's targets: the
# three training logs and two validation logs, raw odometry corrupted by the default protocol
# (corruption seed 0), N = 30, filter seeds 0-3: 20 cells.
#   pfslam sweep tools/sweeps/rbpf-carmen.yaml --workers 2
name: rbpf-carmen
configs: [rbpf]
datasets:
  - {label: intel, path: ../../../shared/data/carmen_radish_corrected/intel-corrected.log.gz}
  - {label: aces, path: ../../../shared/data/carmen_radish_corrected/aces-corrected.log.gz}
  - {label: fr079, path: ../../../shared/data/carmen_radish_corrected/freiburg-079-corrected.log.gz}
  - {label: csail, path: ../../../shared/data/carmen_radish_corrected/csail-corrected.log.gz}
  - {label: belgioioso, path: ../../../shared/data/carmen_radish_corrected/belgioioso-corrected.log.gz}
set: {particles: 30}
seeds: [0, 1, 2, 3]
corruption: {seeds: [0]}
metric: ate_aligned_rmse
dead_reckoning: false
