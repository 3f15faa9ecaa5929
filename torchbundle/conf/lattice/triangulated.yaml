# Any cross-section: filaments at the (y, z) rows of a CSV file, Delaunay
# triangulated (docs/model.md §2); the convex hull is stiff unless the file has a
# third 0/1 "stiff" column. A relative path is taken from the working
# directory, then from the packaged torchbundle/conf folder.
# Built by hydra.utils.instantiate; the keys are typed by the schema lattice/triangulated_schema.
defaults:
  - triangulated_schema
  - _self_

_target_: torchbundle.app.cli.triangulated_lattice
points_file: ???
n: 40
length: 24.0
