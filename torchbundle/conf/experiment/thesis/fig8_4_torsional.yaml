# @package _global_
# Thesis Figure 8.4: torsional buckling of the 5x15 bundle, Nx=0.5, Np=0.1.
defaults:
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped

name: fig8_4_torsional
lattice:
  l: 5
  m: 15
loads:
  nx: 0.5
  np: ${tb_per_node:0.1}
