# @package _global_
# Behaviour labels of the axisymmetric 5x15 bundle over a grid of axial load
# N_x and radial pinch N_p: every scene of the grid in one batched solve with
# per-scene load coefficients, classified by tb.analysis.classify.
#   python -m torchbundle experiment=analysis/phase_diagram_asm
defaults:
  # measured and documented with the 2026 per-node calibration (docs/calibration.md)
  - override /material: thesis_per_node
  - override /lattice: axisymmetric
  - override /render: "off"

name: phase_diagram_asm
job: torchbundle.app.jobs.phase_diagram_asm
params:
  n: null
  nx: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
  np: [0.0, 0.05, 0.1, 0.15, 0.2]
  seed: 0
  max_iter: 3000
  time_limit: 240.0
