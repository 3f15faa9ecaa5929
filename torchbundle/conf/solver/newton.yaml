# Damped Newton on the assembled sparse Hessian (torchbundle.minimize(method="newton")): single filaments.
method: newton
max_iter: 10000
time_limit: null
