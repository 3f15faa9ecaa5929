# Clamped ends as a fixed tangent beyond each end, bent with the model's B_f (docs/model.md §4).
# A boundary condition: bc=joint or bc=joint_pinned place it under bc.conditions.
_target_: torchbundle.ClampedJoint
