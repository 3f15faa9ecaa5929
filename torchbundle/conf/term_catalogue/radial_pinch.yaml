# Inward radial pinch N_p on the outer boundary (docs/model.md §3); axisymmetric and triangulated lattices.
_target_: torchbundle.RadialPinchLoad
force: ${loads.np}
