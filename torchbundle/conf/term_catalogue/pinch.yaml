# Inward pinch on the faces of a Cartesian bundle (docs/model.md §3, thesis 5.32-5.34).
_target_: torchbundle.PinchLoad
force_y: 0.1
force_z: 0.1
