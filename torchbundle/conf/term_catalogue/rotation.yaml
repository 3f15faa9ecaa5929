# Counter-clockwise tangential force N_rot on the boundary filaments (docs/model.md §3).
_target_: torchbundle.RotationLoad
force: ${loads.nrot}
