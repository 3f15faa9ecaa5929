# Straight and diagonal springs between lattice pairs (docs/model.md §3, thesis 5.2); k_diag null = k.
_target_: torchbundle.Springs
k: 0.01
k_diag: null
