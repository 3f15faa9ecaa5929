# @package _global_
# Thesis Figures 6.10-6.11: Nrot=0.025 with the thesis's K=1e-4 and no pinned
# condition: the far ends of the filaments diverge.
defaults:
  - override /lattice: cartesian
  - override /bc: rotation

name: fig6_11_divergence
material:
  k: 1.0e-4
loads:
  nx: 0.0
  np: 0.0
  nrot: 0.025
