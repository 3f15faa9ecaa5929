# The thesis's penalty clamp on the first and last edges (docs/model.md §4).
# A boundary condition: the bc options (conf/bc/) place it, through clamp.yaml, under bc.conditions.
_target_: torchbundle.Clamped
c3: ${material.c3}
