# l concentric rings of m filaments (MODEL.md §2); ring l is the stiff sheath.
kind: axisymmetric
l: 5
m: 15
n: 12
length: 1.4
radius: 1.0
