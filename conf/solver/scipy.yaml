# SciPy L-BFGS-B through the torch bridge (MODEL.md §5).
method: scipy
gtol: 1.0e-5
max_iter: 10000
time_limit: 60.0
