# Bending (docs/model.md §3, thesis 5.4): B_f = b_ext on stiff filaments, else b_int.
# The values are the scene's material (conf/config.yaml), the one source of defaults.
_target_: torchbundle.Bending
b_int: ${material.b_int}
b_ext: ${material.b_ext}
