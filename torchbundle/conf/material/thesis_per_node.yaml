# @package _global_
# The 2026 per-node calibration (docs/calibration.md, "How the per-node defaults were
# chosen"): the thesis's per-node sums and chiral cut, the thesis's penalty clamp,
# K = 0.07, C1 = 1e-3 per node, and the bundle lengths it was calibrated at, L = 1.4
# (axisymmetric) and L = 2.5 (Cartesian), at n = 12; so this option alone rebuilds
# the 2026 per-node scenes:
#   python -m torchbundle material=thesis_per_node
# Loads written ${tb_per_node:v} stay v per node. The library's copy of this preset
# is torchbundle.defaults.THESIS_PER_NODE (tests/test_defaults.py checks that the two agree).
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
  lattice_length:
    axisymmetric: 1.4
    cartesian: 2.5
bc:
  clamp: penalty
