# @package _global_
# Thesis Figure 8.5: torsional buckling of the 5x15 bundle, Nx=0.6, Np=0.1.
defaults:
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped

name: fig8_5_torsional
lattice:
  l: 5
  m: 15
loads:
  nx: 0.6
  np: ${tb_per_node:0.1}
