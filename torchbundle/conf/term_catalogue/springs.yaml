# Straight and diagonal springs between lattice pairs (docs/model.md §3, thesis 5.2); k_diag null = k.
_target_: torchbundle.Springs
k: ${material.k}
k_diag: ${material.k_diag}
