# l concentric rings of m filaments (MODEL.md §2); ring l is the stiff sheath.
kind: axisymmetric
l: 5
m: 15
n: 40
length: 24.0
radius: 1.0
