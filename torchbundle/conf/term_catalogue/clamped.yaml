# The thesis's penalty clamp on the first and last edges (docs/model.md §4).
# A boundary condition: normally set through bc=..., listed here for completeness.
_target_: torchbundle.Clamped
c3: 1000.0
