# Pinned far end (docs/model.md §4, thesis 5.35); twist turns the end cross-section (radians).
# A boundary condition: normally set through bc=..., listed here for completeness.
_target_: torchbundle.Pinned
c3: 1000.0
twist: 0.0
