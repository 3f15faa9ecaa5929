# Clamped ends as a fixed tangent beyond each end, bent with the model's B_f (docs/model.md §4).
# A boundary condition: normally set through bc=... bc.clamp=joint, listed here for completeness.
_target_: torchbundle.ClampedJoint
