# Choosing configs/carmen.yaml's settings on the TRAINING logs only (docs/evaluation.md): the
# shipped per-log configs differed only in the yaw handling of the scan match and in l_free, so the
# one config is measured with each variant on all three logs, at N = 30 and 100, on raw odometry
# corrupted by the default protocol. The full protocol (corruption seeds 0-2 x filter seeds 0-3)
# is 3 x 2 x 2 x 12 = 144 cells; this reduced matrix (corruption seed 0, filter seed 0) is 12,
# sized for a shared 2-core machine.
#   pfslam sweep tools/sweeps/carmen-config.yaml --workers 2
name: carmen-config
configs: [carmen]
datasets:
  - {label: intel, path: ../../../shared/data/carmen_radish_corrected/intel-corrected.log.gz}
  - {label: aces, path: ../../../shared/data/carmen_radish_corrected/aces-corrected.log.gz}
  - {label: fr079, path: ../../../shared/data/carmen_radish_corrected/freiburg-079-corrected.log.gz}
set:
  particles: [30, 100]
  observation.params.prior_yaw_deg: [1.0, 3.0]
  output.map_png: false
seeds: [0]
corruption: {seeds: [0]}
metric: ate_aligned_rmse
