# @package _global_
# Thesis Figure 6.1: a pinched Cartesian bundle, Nx=0, Ny=Nz=0.0625.
defaults:
  - override /lattice: cartesian
  - override /bc: clamped_clamped

name: fig6_1_pinched
loads:
  nx: 0.0
  ny: ${tb_per_node:0.0625}
  nz: ${tb_per_node:0.0625}
  np: 0.0
