# @package _global_
# Thesis Figure 6.7: rotation load Nrot=0.00625 with clamped ends and no pinned
# condition (thesis 6.2), so the far end can turn.
defaults:
  - override /lattice: cartesian
  - override /bc: rotation

name: fig6_7_rotation
loads:
  nx: 0.0
  np: 0.0
  nrot: ${tb_per_node:0.00625}
