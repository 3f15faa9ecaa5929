# @package _global_
# A measured-style cross-section (thesis 7.4, docs/model.md §2 triangulated):
# 61 axon centres of a jittered hexagonal fascicle, generated (not measured)
# by experiments/data/make_jittered_fascicle.py into torchbundle/conf/data/; Delaunay pairs and cells,
# the convex hull as the stiff sheath. The default scene's loads (Nx = 0.4,
# Np = 0.1) and the calibrated axisymmetric geometry (radius 1, n = 12,
# L = 1.4), with the sheath closed by Containment (docs/containment.md).
# Measured once (solver=scipy, seed 0): converged in 361 iterations, 5 s on
# the shared 2-core machine.
#   python -m torchbundle experiment=cross_section/jittered_fascicle
defaults:
  - /term_catalogue@params.term_library.containment: containment
  # measured and documented with the 2026 per-node calibration (docs/calibration.md)
  - override /material: thesis_per_node
  - override /lattice: triangulated

name: jittered_fascicle
lattice:
  points_file: data/jittered_fascicle.csv  # found in the packaged conf/ folder
  n: 12
  length: 1.4
terms:
  - ${params.term_library.containment}
params:
  term_library:
    containment:
      # jitter leaves some interior axons 0.02 from the hull: a smaller margin
      margin: 0.005
