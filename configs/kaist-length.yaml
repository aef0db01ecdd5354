# Benchmark: the simulator's kaist-length preset (~19 min of driving, 116,050 lidar scans, as long
# as the real KAIST log) with the filter at full rate:
#   python tools/bench.py --end-to-end configs/kaist-length.yaml
# 0.25 m cells and a gain of 20: on this 7.5 km drive dead reckoning drifts further than on the
# city loop, and coarser cells with readier whole-cell moves correct more of it (docs/benchmarks.md).
extends: default
dataset:     {params: {preset: kaist-length}}
observation: {params: {refine_min_gain: 20}}
mapper:      {params: {resolution: 0.25}}
# texture cells: those of the map
texture:     {params: {resolution: null}}
