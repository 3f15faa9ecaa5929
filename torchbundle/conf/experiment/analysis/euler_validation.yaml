# @package _global_
# Critical loads of a single filament against Euler's (pinned; ClampedJoint +
# pinned; the thesis's Clamped + pinned), their convergence order in n, the
# effect of the penalty c3, and a continuation across the pinned Euler load.
# Writes euler_validation.json and three figures. About a minute on one thread.
#   python -m torchbundle experiment=analysis/euler_validation
defaults:
  - override /lattice: cartesian
  - override /bc: pinned_pinned
  - override /render: "off"

name: euler_validation
job: torchbundle.app.jobs.euler_validation
# The scene the config describes is the single filament of the job (B = 1, L = 1).
lattice:
  l: 1
  m: 1
  n: 64
  length: 1.0
material:
  b_int: 1.0
  b_ext: 1.0
  c3: 1.0e7
loads:
  nx: 0.0
  np: 0.0
params:
  ns: [8, 16, 32, 64, 128]
  B: 1.0
  L: 1.0
  c3: 1.0e7
  c3_study: [1.0, 10.0, 100.0, 1000.0, 1.0e4, 1.0e6, 1.0e8, 1.0e10]
  n_c3: 64
  path_n: 32
  path_fractions: [0.6, 0.8, 0.9, 0.95, 1.02, 1.05, 1.1, 1.2, 1.3, 1.4]
  rtol: 1.0e-9
