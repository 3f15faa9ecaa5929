# @package _global_
# Thesis Figure 6.12: Nrot=0.025 with ten times stiffer springs, K=1e-3
# (compare fig6_11_divergence).
defaults:
  - override /lattice: cartesian
  - override /bc: rotation

name: fig6_12_stiff_springs
material:
  # the thesis's K = 1e-3 (per node) at the 5x5 spacing 0.25 and r = L/12, per unit
  # length: tb.energy.springs.thesis_equivalent(1e-3, 1e-3, 0.25, 1.9 / 12)
  k: 0.01275
  k_diag: 0.00258
loads:
  nx: 0.0
  np: 0.0
  nrot: ${tb_per_node:0.025}
