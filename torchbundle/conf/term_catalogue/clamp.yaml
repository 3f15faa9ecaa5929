# The clamp the bc options (conf/bc/) place on their clamped ends (docs/model.md §4):
# bc.clamp=joint (default) is ClampedJoint, bc.clamp=penalty is the thesis's Clamped(c3)
# (O(1/n^2) Euler loads; c3 unused). A bc option sets `end` (base, far or both).
_target_: torchbundle.boundary.clamp
kind: ${bc.clamp}
c3: ${material.c3}
end: both
