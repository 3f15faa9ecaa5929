# @package _global_
# Thesis Figure 6.12: Nrot=0.025 with ten times stiffer springs, K=1e-3
# (compare fig6_11_divergence).
defaults:
  - override /lattice: cartesian
  - override /bc: rotation

name: fig6_12_stiff_springs
material:
  k: 1.0e-3
loads:
  nx: 0.0
  np: 0.0
  nrot: 0.025
