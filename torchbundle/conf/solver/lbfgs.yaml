# torch.optim.LBFGS with strong Wolfe line search (docs/model.md §5).
method: lbfgs
max_iter: 10000
# No wall-clock limit unless asked (solver.time_limit=SECONDS).
time_limit: null
