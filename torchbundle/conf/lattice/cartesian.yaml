# l rows (z) by m columns (y) of filaments (docs/model.md §2); the outer frame is stiff.
kind: cartesian
l: 5
m: 5
n: 12
length: 2.5
width: 1.0
height: 1.0
