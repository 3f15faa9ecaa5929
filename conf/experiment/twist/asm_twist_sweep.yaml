# @package _global_
# Torsion by displacement (beyond the thesis; MODEL.md §4 Pinned twist):
# the axisymmetric 5×15 bundle, clamped and pinned, with no loads; the
# pinned end cross-section is turned through each angle in turn
# (continuation from the previous minimum) and the torque dE*/dτ is taken
# by autograd. Outputs: twist_sweep.npz, torque.png, renders at render_at.
#   python -m torchbundle experiment=twist/asm_twist_sweep
defaults:
  - override /lattice: axisymmetric
  - override /bc: clamped_pinned
  - override /solver: scipy

name: asm_twist_sweep
job: torchbundle.twist.twist_sweep
lattice:
  l: 5
  m: 15
  n: 20
  length: 6.0
loads:
  nx: 0.0
  np: 0.0
solver:
  time_limit: 120.0
params:
  angles: [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0]
  render_at: [1.0, 3.0]
