# @package _global_
# Torsion by displacement (beyond the thesis; docs/model.md §4 Pinned twist):
# the axisymmetric 5×15 bundle with the calibrated defaults (conf/config.yaml,
# conf/lattice/axisymmetric.yaml), clamped and pinned, with no loads; the
# pinned end cross-section is turned through each angle in turn
# (continuation from the previous minimum) and the torque dE*/dτ is taken
# by autograd. Outputs: twist_sweep.npz, torque.png, renders at render_at.
#   python -m torchbundle experiment=twist/asm_twist_sweep
defaults:
  # measured and documented with the 2026 per-node calibration (docs/calibration.md)
  - override /material: thesis_per_node
  - override /lattice: axisymmetric
  - override /bc: clamped_clamped
  - override /solver: scipy

name: asm_twist_sweep
job: torchbundle.app.jobs.twist_sweep
lattice:  # length 1.4, the per-node calibration's (material.lattice_length)
  l: 5
  m: 15
loads:
  nx: 0.0
  np: 0.0
solver:
  time_limit: 120.0
params:
  # Up to 1.5 rad: an inextensible outer filament (radius 1, L = 1.4) cannot
  # reach a cross-section turned by more than 2 asin(L / 2) = 1.55 rad.
  angles: [0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0, 1.125, 1.25, 1.375, 1.5]
  render_at: [0.75, 1.5]
