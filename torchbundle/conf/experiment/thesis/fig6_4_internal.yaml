# @package _global_
# Thesis Figure 6.4: internal buckling, Nx=0.1875, Ny=Nz=0.00625.
# At the default L=2.5 this load leaves the 5x5 bundle straight (interior
# deflection 0.005 of the bundle radius, experiments/calibration/README.md); the
# interior buckles with an almost undeformed boundary only from L = 3.2.
defaults:
  - override /lattice: cartesian
  - override /bc: clamped_clamped

name: fig6_4_internal
lattice:
  length: 3.2
loads:
  nx: 0.1875
  ny: ${tb_per_node:0.00625}
  nz: ${tb_per_node:0.00625}
  np: 0.0
