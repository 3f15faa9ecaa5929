# @package _global_
# A measured-style cross-section (thesis 7.4, MODEL.md §2 triangulated):
# 61 axon centres of a jittered hexagonal fascicle, generated (not measured)
# by experiments/data/make_jittered_fascicle.py; Delaunay pairs and cells,
# the convex hull as the stiff sheath. Mildly compressed and radially
# pinched, with the sheath closed by Containment (docs/containment.md).
# Measured once (solver=scipy, seed 0): converged in 899 iterations, 17 s on
# the shared 2-core machine. At nx = 0.2 this bundle collapses (end shortening 97%,
# no convergence in 60 s), and at nx = 0.15 it stays straight.
#   python -m torchbundle experiment=cross_section/jittered_fascicle
defaults:
  - /terms@params.term_library.containment: containment
  - override /lattice: triangulated

name: jittered_fascicle
lattice:
  points_file: experiments/data/jittered_fascicle.csv
  n: 20
  length: 6.0
loads:
  nx: 0.1
  np: 0.06
terms:
  - ${params.term_library.containment}
params:
  term_library:
    containment:
      # jitter leaves some interior axons 0.02 from the hull: a smaller margin
      margin: 0.005
