# Pinned far end (docs/model.md §4, thesis 5.35); twist turns the end cross-section (radians).
# A boundary condition: the bc options (conf/bc/) place it under bc.conditions.
_target_: torchbundle.Pinned
c3: ${material.c3}
twist: ${bc.twist}
