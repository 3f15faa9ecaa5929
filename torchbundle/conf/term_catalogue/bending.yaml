# Bending (docs/model.md §3, thesis 5.4): B_f = b_ext on stiff filaments, else b_int.
_target_: torchbundle.Bending
b_int: 1.0
b_ext: 10.0
