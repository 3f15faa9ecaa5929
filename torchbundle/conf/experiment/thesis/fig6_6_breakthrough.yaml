# @package _global_
# Thesis Figure 6.6: breakthrough buckling, Nx=0.5625, Ny=Nz=0.00625.
defaults:
  - override /lattice: cartesian
  - override /bc: clamped_clamped

name: fig6_6_breakthrough
loads:
  nx: 0.5625
  ny: ${tb_per_node:0.00625}
  nz: ${tb_per_node:0.00625}
  np: 0.0
