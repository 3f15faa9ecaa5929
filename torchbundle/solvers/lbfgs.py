"""torch.optim.LBFGS with strong Wolfe line search, the convergence test of
docs/model.md (gradient RMS), restarts after a stall, and the best finite state kept."""
from __future__ import annotations

import math
import time

import torch

from ._track import _attach_partial, _backoff_value, _Converged, _finish, _Stalled, _Tracker
from .result import IterationInfo, grad_rms


def _torch_lbfgs(model, q0, *, gtol, max_iter, time_limit, history_size, callback, on_nonfinite):
    t0 = time.perf_counter()
    tracker = _Tracker(gtol, time_limit, t0)
    param = torch.nn.Parameter(q0.detach().clone())
    # torch's own tolerances are disabled (its test is max-abs, docs/model.md §5
    # asks for RMS): convergence, stalls and time limits are caught in the closure.
    def make_opt(iters):
        return torch.optim.LBFGS([param], lr=1, max_iter=iters, max_eval=3 * iters + 25, tolerance_grad=0.0,
                                 tolerance_change=0.0, history_size=history_size, line_search_fn="strong_wolfe")

    opt = make_opt(max_iter)
    history: list = []
    huge = torch.tensor(torch.finfo(param.dtype).max / 4, dtype=param.dtype)
    stall = {"best": math.inf, "since": 0}
    before = {"iters": 0}  # iterations of earlier runs, before a restart

    def n_iter():
        return before["iters"] + (opt.state[param].get("n_iter", 0) if param in opt.state else 0)

    def closure():
        opt.zero_grad()
        e = model.energy(param)
        if not torch.isfinite(e):
            # A line-search trial left the finite region: a huge finite value
            # makes it backtrack. The state is never stored.
            tracker.reject()
            param.grad = torch.zeros_like(param)
            stall["since"] += 1
            if tracker.best_q is None or stall["since"] > 100:
                raise _Stalled
            return torch.tensor(_backoff_value(tracker, float(huge)), dtype=param.dtype)
        e.backward()
        it = n_iter()
        tracker.record(param, e, param.grad)
        if len(history) < it:
            history.append(tracker.best_e)
            if callback is not None:
                callback(IterationInfo(it, tracker.best_e, float(grad_rms(tracker.best_g)), time.perf_counter() - t0,
                                       tracker.evals))
        if tracker.best_e < stall["best"] - 1e-15 * abs(stall["best"] if math.isfinite(stall["best"]) else 0):
            stall["best"], stall["since"] = tracker.best_e, 0
        else:
            stall["since"] += 1
            if stall["since"] > 100:
                raise _Stalled
        return e

    converged = False
    try:
        for restart in range(3):
            e_start = tracker.best_e
            try:
                opt.step(closure)
                message = (f"reached max_iter={max_iter} (gradient RMS above gtol)" if n_iter() >= max_iter
                           else "stopped: the line search could make no progress (gradient RMS above gtol)")
            except _Converged:
                converged = not tracker.timed_out
                message = "converged: gradient RMS <= gtol" if converged else f"reached time_limit={time_limit}s"
                break
            except _Stalled:
                message = "stopped: no decrease in 100 evaluations (gradient RMS above gtol)"
            # A curvature pair from where the gradient was huge (a start near a
            # fold: 1e20) leaves torch's L-BFGS taking steps too small to lower the
            # energy. Restart from the best state with an empty memory, while that helps.
            if (tracker.best_q is None or tracker.blocked or n_iter() >= max_iter or restart == 2
                    or not tracker.best_e < e_start):
                break
            before["iters"] = n_iter()
            with torch.no_grad():
                param.copy_(tracker.best_q)
            opt = make_opt(max_iter - before["iters"])
            stall["best"], stall["since"] = tracker.best_e, 0
    except KeyboardInterrupt as exc:
        _attach_partial(exc, model, tracker, q0, n_iter(), t0, "lbfgs", history)
        raise
    if tracker.best_q is not None:
        history.append(tracker.best_e)
    return _finish(model, tracker, q0, converged, n_iter(), t0, message, "lbfgs", history, on_nonfinite,
                   hit_max_iter=n_iter() >= max_iter)

