# l rows (z) by m columns (y) of filaments (docs/model.md §2); the outer frame is stiff.
# Built by hydra.utils.instantiate; the keys are typed by the schema lattice/cartesian_schema.
defaults:
  - cartesian_schema
  - _self_

_target_: torchbundle.CartesianLattice
l: 5
m: 5
n: 12
# the material's calibrated length (material.lattice_length: 1.9 per_length, 2.5 thesis_per_node)
length: ${material.lattice_length.cartesian}
width: 1.0
height: 1.0
