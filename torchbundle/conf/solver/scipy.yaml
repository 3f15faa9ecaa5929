# SciPy L-BFGS-B through the torch bridge (docs/model.md §5).
method: scipy
max_iter: 10000
time_limit: null
# The variables of L-BFGS: edges (the angles q) or joints (the turn at each
# joint; 2-4x fewer evaluations for one filament of n >= 64, slower on a bundle).
coordinates: edges
