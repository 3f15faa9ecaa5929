# Counter-clockwise tangential force N_rot on the boundary filaments (MODEL.md §3).
_target_: torchbundle.RotationLoad
force: 0.01
