# @package _global_
# Breakthrough load of the axisymmetric 5x15 bundle under a radial pinch
# N_p = 0.2 by seed consistency (thesis 8.2.2; the thesis puts it between
# N_x = 0.61 and 0.64): each axial load solved from several random seeds in
# one batched solve, the critical load the lowest whose breakthrough fraction
# reaches `level`; plus a continuation from seed 0 and its animation.
# The project's default (calibrated) material and lattice (conf/config.yaml);
# params.n, when set, overrides lattice.n (null: the lattice's own n).
#   python -m torchbundle experiment=analysis/breakthrough_np02
defaults:
  # measured and documented with the 2026 per-node calibration (docs/calibration.md)
  - override /material: thesis_per_node
  - override /lattice: axisymmetric
  - override /render: "off"

name: breakthrough_np02
job: torchbundle.app.jobs.breakthrough_np02
loads:
  nx: 0.6
  np: 0.2
params:
  n: null
  np: 0.2
  loads: [0.5, 0.55, 0.6, 0.65, 0.7, 0.8]
  seeds: [0, 1, 2, 3, 4, 5]
  level: 0.5
  max_iter: 3000
  time_limit: 45.0
  path: true
  animate: true
