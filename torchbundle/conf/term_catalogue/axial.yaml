# Compressive end load N_x on every end node (docs/model.md §3, thesis 5.31).
_target_: torchbundle.AxialLoad
force: ${loads.nx}
