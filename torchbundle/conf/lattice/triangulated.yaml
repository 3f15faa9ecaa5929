# Any cross-section: filaments at the (y, z) rows of a CSV file, Delaunay
# triangulated (docs/model.md §2); the convex hull is stiff unless the file has a
# third 0/1 "stiff" column. A relative path is taken from the working
# directory, then from the repository root.
kind: triangulated
points_file: ???
n: 40
length: 24.0
