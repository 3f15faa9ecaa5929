# Sheath containment (beyond the thesis, docs/containment.md): interior nodes stay
# inside the polygon of the boundary nodes at each layer, margin inside it.
_target_: torchbundle.Containment
c: 100.0
margin: 0.05
