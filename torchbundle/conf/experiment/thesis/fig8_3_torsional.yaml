# @package _global_
# Thesis Figure 8.3: torsional buckling of the 5x15 bundle, Nx=0.4, Np=0.1.
defaults:
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped

name: fig8_3_torsional
lattice:
  l: 5
  m: 15
loads:
  nx: 0.4
  np: ${tb_per_node:0.1}
