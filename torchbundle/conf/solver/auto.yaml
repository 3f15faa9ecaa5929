# The default: the solver picks the method (torchbundle.minimize(method="auto")).
# No wall-clock limit (time_limit: null): a run stops at gtol or max_iter.
method: auto
gtol: 1.0e-5
max_iter: 10000
time_limit: null
