# @package _global_
# The 2026 per-node calibration (docs/calibration.md, "How the per-node defaults were
# chosen"): the thesis's per-node sums and chiral cut, the thesis's penalty clamp, and
# K = 0.07, C1 = 1e-3 per node. It was calibrated with L = 1.4 (axisymmetric) and
# L = 2.5 (Cartesian) at n = 12: give those with lattice.length (the experiments that
# use this option do). Loads written ${tb_per_node:v} stay v per node.
#   python -m torchbundle material=thesis_per_node lattice.length=1.4
material:
  b_int: 0.01
  b_ext: 0.1
  k: 0.07
  k_diag: null
  c1: 1.0e-3
  c2: 4.0
  c3: 100.0
  scaling: thesis
  cut: thesis
  thesis_n: 12
bc:
  clamp: penalty
