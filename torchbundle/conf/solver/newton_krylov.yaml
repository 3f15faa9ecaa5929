# Trust-region Newton-Krylov on Hessian-vector products, block-preconditioned
# (torchbundle.minimize(method="newton_krylov"): what auto runs on every bundle).
method: newton_krylov
max_iter: 10000
time_limit: null
