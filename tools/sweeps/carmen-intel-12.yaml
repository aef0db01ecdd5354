# A 12-cell CARMEN sweep (the scaling check of issue 23): intel, N = 30, corruption seeds 0-2 x
# filter seeds 0-3.
#   pfslam sweep tools/sweeps/carmen-intel-12.yaml --workers 2
name: carmen-intel-12
configs: [carmen]
datasets:
  - {label: intel, path: ../../../shared/data/carmen_radish_corrected/intel-corrected.log.gz}
set: {particles: 30, output.map_png: false}
seeds: [0, 1, 2, 3]
corruption: {seeds: [0, 1, 2]}
