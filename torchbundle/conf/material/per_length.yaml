# The recalibrated material (docs/calibration.md, "Recalibrated"): stiffnesses and
# penalties per unit length of filament (scaling: per_length) with the achiral
# non-overlap cut, found by experiments/calibration/recalibrate.py together with the
# bundle lengths of conf/lattice/{axisymmetric,cartesian}.yaml and the joint clamp
# (bc.clamp: joint, the schema's default). Keys: docs/model.md §3-4, §6.
b_int: 0.01
b_ext: 0.1
k: 0.15
k_diag: 0.03
c1: 0.1
c2: 4.0
c3: 100.0
scaling: per_length
cut: achiral
# ${tb_per_node:v} reads a per-node value v (the thesis's loads) at this n:
# v * thesis_n / lattice.length per unit length.
thesis_n: 12
