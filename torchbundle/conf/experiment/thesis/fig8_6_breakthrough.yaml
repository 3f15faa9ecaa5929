# @package _global_
# Thesis Figure 8.6: breakthrough buckling without pinch, Nx=0.6, Np=0.
defaults:
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped

name: fig8_6_breakthrough
loads:
  nx: 0.6
  np: 0.0
