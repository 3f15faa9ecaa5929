# @package _global_
# Thesis Figure 8.1: a pinched axisymmetric bundle, Nx=0.1, Np=0.2.
defaults:
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped

name: fig8_1_pinched
loads:
  nx: 0.1
  np: ${tb_per_node:0.2}
