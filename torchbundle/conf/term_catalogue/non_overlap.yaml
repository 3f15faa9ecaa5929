# Tetrahedral-volume penalty C1 h(V/V0) (docs/model.md §3, thesis 5.3); signed: false is the thesis's |w|.
_target_: torchbundle.NonOverlap
c1: ${material.c1}
c2: ${material.c2}
signed: ${material.signed}
cut: ${material.cut}
