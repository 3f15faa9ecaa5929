# Tetrahedral-volume penalty C1 h(V/V0) (docs/model.md §3, thesis 5.3); signed: false is the thesis's |w|.
_target_: torchbundle.NonOverlap
c1: 1.0e-3
c2: 1.0
signed: true
