# l concentric rings of m filaments (docs/model.md §2); ring l is the stiff sheath.
# Built by hydra.utils.instantiate; the keys are typed by the schema lattice/axisymmetric_schema.
defaults:
  - axisymmetric_schema
  - _self_

_target_: torchbundle.AxisymmetricLattice
l: 5
m: 15
n: 12
# the material's calibrated length (material.lattice_length: 1.15 per_length, 1.4 thesis_per_node)
length: ${material.lattice_length.axisymmetric}
radius: 1.0
