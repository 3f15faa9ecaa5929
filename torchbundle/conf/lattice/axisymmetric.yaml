# l concentric rings of m filaments (docs/model.md §2); ring l is the stiff sheath.
kind: axisymmetric
l: 5
m: 15
n: 12
length: 1.4
radius: 1.0
