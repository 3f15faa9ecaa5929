# @package _global_
# Thesis Figures 6.10-6.11: Nrot=0.025 with the thesis's K=1e-4 and no pinned
# condition: the far ends of the filaments diverge.
defaults:
  - override /lattice: cartesian
  - override /bc: rotation

name: fig6_11_divergence
material:
  # the thesis's K = 1e-4 (per node) at the 5x5 spacing 0.25 and r = L/12, per unit
  # length: tb.energy.springs.thesis_equivalent(1e-4, 1e-4, 0.25, 1.9 / 12)
  k: 0.001275
  k_diag: 0.000258
loads:
  nx: 0.0
  np: 0.0
  nrot: ${tb_per_node:0.025}
