# @package _global_
# Thesis Figure 8.7: breakthrough buckling, Nx=0.7, Np=0.1.
defaults:
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped

name: fig8_7_breakthrough
loads:
  nx: 0.7
  np: ${tb_per_node:0.1}
# The slowest scenario (3,721 iterations, 42 s on a shared 2-core machine with
# lbfgs). No wall-clock limit: the label must not depend on the machine's speed.
