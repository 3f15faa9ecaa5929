# torch.optim.LBFGS with strong Wolfe line search (docs/model.md §5).
method: lbfgs
gtol: 1.0e-5
max_iter: 10000
# Wall-clock limit (s) so the default scene finishes in about a minute.
time_limit: 60.0
