# Clamped ends as a fixed tangent beyond each end, bent with the model's B_f (docs/model.md §4).
# A boundary condition: bc.clamp=joint places it (through clamp.yaml) under bc.conditions.
_target_: torchbundle.ClampedJoint
