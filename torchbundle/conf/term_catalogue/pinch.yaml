# Inward pinch on the faces of a Cartesian bundle (docs/model.md §3, thesis 5.32-5.34).
_target_: torchbundle.PinchLoad
force_y: ${loads.ny}
force_z: ${loads.nz}
