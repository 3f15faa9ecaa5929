# The default: the solver picks the method (torchbundle.minimize(method="auto")).
# No wall-clock limit (time_limit: null): a run stops at gtol or max_iter. Every solver
# option takes gtol from the schema: 1e-5, torchbundle.defaults.GTOL (solver.gtol=... sets it).
method: auto
max_iter: 10000
time_limit: null
