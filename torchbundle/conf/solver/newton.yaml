# Second-order Newton-Krylov on exact Hessian-vector products (torchbundle.minimize(method="newton")).
method: newton
gtol: 1.0e-5
max_iter: 10000
time_limit: null
