# The recalibrated material (docs/calibration.md, "Recalibrated"): stiffnesses and
# penalties per unit length of filament (scaling: per_length) with the achiral
# non-overlap cut, found by experiments/calibration/recalibrate.py together with the
# bundle lengths below and the joint clamp (bc.clamp: joint, the schema's default).
# Keys: docs/model.md §3-4, §6. The library's copy of this preset, which the Python
# signatures and the schema follow, is torchbundle.defaults.PER_LENGTH
# (tests/test_defaults.py checks that the two agree).
b_int: 0.01
b_ext: 0.1
k: 0.15
k_diag: 0.03
c1: 0.1
c2: 4.0
c3: 100.0
scaling: per_length
cut: achiral
# The bundle lengths it was calibrated at: lattice.length of lattice=axisymmetric and
# lattice=cartesian reads them (lattice.length=... still sets a length of your own).
lattice_length:
  axisymmetric: 1.15
  cartesian: 1.9
# ${tb_per_node:v} reads a per-node value v (the thesis's loads) at material.thesis_n
# nodes (12, the schema's default: torchbundle.defaults.THESIS_N):
# v * thesis_n / lattice.length per unit length.
