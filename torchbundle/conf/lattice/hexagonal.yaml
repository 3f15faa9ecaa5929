# A hexagonal patch: a centre filament and `rings` rings around it,
# 1 + 3 rings (rings + 1) filaments at uniform density (docs/model.md §2,
# thesis 7.4); triangulated, the hull is the stiff sheath. 4 rings of
# spacing 0.25 give 61 filaments inside a unit radius.
# Built by hydra.utils.instantiate; the keys are typed by the schema lattice/hexagonal_schema.
defaults:
  - hexagonal_schema
  - _self_

_target_: torchbundle.HexagonalLattice
rings: 4
spacing: 0.25
n: 40
length: 24.0
