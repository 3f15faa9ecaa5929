# @package _global_
# Recovery of the material from noisy node positions (issue 15): synthetic
# observations of an axisymmetric bundle (clamped + pinned) under three loads
# (N_x, N_p) at known b_int, b_ext, k, with Gaussian noise of `noise` x radius
# on every free node coordinate, fitted by tb.fit (L-BFGS-B, implicit
# gradients) from `start_factor` x the truth. Writes recover_material.json
# (fitted values, errors against the truth, Gauss-Newton standard errors,
# history) and recover_material.png. The study is torchbundle.fit.recover_material.
#   python -m torchbundle experiment=fit/recover_material
defaults:
  # measured and documented with the 2026 per-node calibration (docs/calibration.md)
  - override /material: thesis_per_node
  - override /lattice: axisymmetric
  - override /render: "off"

name: recover_material
job: torchbundle.app.jobs.recover_material
params:
  l: 2
  m: 4
  n: 8
  length: 4.0
  radius: 1.0
  truth: {b_int: 0.01, b_ext: 0.1, k: 0.07}
  fixed: {c1: 1.0e-3, c2: 4.0, c3: 100.0}
  loads: [[0.0, 0.04], [0.0, 0.08], [0.0, 0.12]]  # (N_x, N_p) per scene: radial pinches
  noise: 0.01
  start_factor: 2.0
  bound_factor: 4.0
  seed: 0
  gtol: 1.0e-10
