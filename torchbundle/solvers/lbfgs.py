"""torch.optim.LBFGS with strong Wolfe line search, the convergence test of
docs/model.md (gradient RMS), restarts after a stall, and the best finite state kept.

Where torch's L-BFGS gives up short of ``gtol``, the solve goes on from the
best state, with an empty memory, in :func:`_polish`: an L-BFGS of its own
whose line search reads the gradient where the energy cannot. Near a float32
minimum the energy's rounding (``|E| eps`` and more) is larger than the
decrease a step makes, so torch's sufficient-decrease test fails on noise and
its line search stops, while the gradient still resolves the states. The
polish takes a step when the energy falls (Armijo), or when it is within its
float resolution of the start and the directional derivative along the step
has risen from ``g·d`` to at most ``0.8 |g·d|`` ("approximate Wolfe", Hager
and Zhang, SIAM J. Optim. 16 (2005) 170): the trapezoid rule over the step
then says the energy fell. That is how newton.py's float32 acceptance reads
the gradient too. It stops when neither test passes along the steepest
descent, after ``STALL_ITERATIONS`` iterations that better nothing, when
three line searches in a row meet a non-finite trial (a non-finite region
is not the float floor; it does not start where torch's solve ended against
one), at ``max_iter`` or
at ``time_limit``, and its message says which. Within the energy's
resolution the best state is the one with the smallest gradient
(:meth:`._track._Tracker.set_noise`).

A trial whose gradient is finite but whose square overflows (a float32
non-overlap barrier near ``exp(88)``) is rejected like a non-finite one once
the solve holds a state whose square does not: in torch's line search such a
trial turned the step into NaN, and every later trial with it. (A start
whose square overflows, a fold in float32, is kept: torch's first step is
scaled by ``1/|g|_1`` and leaves it.)
"""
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
        return before["iters"] + (opt.state[param].get("n_iter", 0) if opt is not None and param in opt.state else 0)

    def closure():
        opt.zero_grad()
        e = model.energy(param)
        if torch.isfinite(e):
            e.backward()
        if not (torch.isfinite(e) and (_usable(param.grad) or tracker.best_q is None or not _usable(tracker.best_g))):
            # A line-search trial left the finite region: a huge finite value
            # makes it backtrack. The state is never stored.
            tracker.reject()
            param.grad = torch.zeros_like(param)
            stall["since"] += 1
            if tracker.best_q is None or stall["since"] > 100:
                raise _Stalled
            return torch.tensor(_backoff_value(tracker, float(huge)), dtype=param.dtype)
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
            # fold: 1e20) leaves torch's L-BFGS taking steps too small to lower
            # the energy, and a NaN that got into its direction makes every
            # later trial NaN. Restart from the best state with an empty memory,
            # while that helps; not where the best state lies against a
            # non-finite region (a restart would only walk into it again).
            poisoned = not bool(torch.isfinite(param.detach()).all())
            if (tracker.best_q is None or (tracker.blocked and not poisoned) or n_iter() >= max_iter
                    or restart == 2 or not tracker.best_e < e_start):
                break
            before["iters"] = n_iter()
            with torch.no_grad():
                param.copy_(tracker.best_q)
            opt = make_opt(max_iter - before["iters"])
            stall["best"], stall["since"] = tracker.best_e, 0
        if (not converged and not tracker.timed_out and tracker.best_q is not None and not tracker.blocked
                and n_iter() < max_iter):
            before["iters"], opt = n_iter(), None
            message = _polish(model, tracker, max_iter, history_size, callback, history, before, t0)
    except _Converged:  # in the polish
        converged = not tracker.timed_out
        message = "converged: gradient RMS <= gtol" if converged else f"reached time_limit={time_limit}s"
    except KeyboardInterrupt as exc:
        _attach_partial(exc, model, tracker, q0, n_iter(), t0, "lbfgs", history)
        raise
    if tracker.best_q is not None:
        history.append(tracker.best_e)
    return _finish(model, tracker, q0, converged, n_iter(), t0, message, "lbfgs", history, on_nonfinite,
                   hit_max_iter=n_iter() >= max_iter)


# Shared by the two hand-written L-BFGS loops (this module's polish and
# :mod:`.batched`):
# * a curvature pair (s, y) is stored only when s.y > CURVATURE_RTOL |s| |y|
#   (a pair of almost no curvature would make the inverse-Hessian estimate
#   blow up along s);
# * a solve stops after STALL_ITERATIONS iterations without progress: the
#   polish when the best state stays as it was (the energy within its
#   resolution and no smaller gradient), the batched loop when the energy
#   falls by less than 1e-14 of itself; at the float floor each further step
#   only trades one rounding for another.
# Their first steps differ on purpose: the polish starts at a converged
# L-BFGS state, near the float floor, so its steepest-descent step moves no
# angle more than POLISH_FIRST_STEP; the batched loop starts from a random
# state, where BATCHED_FIRST_STEP lets the line search find the scale in a
# few backtracks.
CURVATURE_RTOL = 1e-10
STALL_ITERATIONS = 30
POLISH_FIRST_STEP = 1e-2   # rad
BATCHED_FIRST_STEP = 0.1   # rad


def _usable(g) -> bool:
    """A gradient the L-BFGS arithmetic can carry: finite, and so is its square norm."""
    return g is not None and bool(torch.isfinite((g * g).sum()))


def _polish(model, tracker, max_iter, history_size, callback, history, count, t0) -> str:
    """Go on from ``tracker``'s best state with an L-BFGS whose line search
    accepts on the gradient where the energy is below its float resolution
    (module docstring). Raises ``_Converged`` (``gtol`` or ``time_limit``, from
    the tracker) or returns the message of why it stopped; ``count["iters"]``
    counts its iterations on top of the ones before."""
    x, e, g = tracker.best_q.clone(), tracker.best_e, tracker.best_g.clone()
    with torch.no_grad():
        scale = sum(float(v.detach().abs().sum()) for v in model.energies(x).values())
    # the energy's float resolution: a sum's rounding grows with the sum of
    # the magnitudes added, and the terms' own sums are sums of such too
    noise = 100 * torch.finfo(x.dtype).eps * max(scale, abs(e), torch.finfo(x.dtype).tiny)
    tracker.set_noise(noise)
    S: list = []
    Y: list = []
    since, last = 0, tracker.best_q  # polish iterations since the best state last changed
    walled = 0  # line searches in a row that met a non-finite trial
    while count["iters"] < max_iter:
        d = _direction(g, S, Y)
        gtd = float((g * d).sum())
        if not gtd < 0:
            S.clear()
            Y.clear()
            d = _direction(g, S, Y)
            gtd = float((g * d).sum())
        nonfinite = tracker.nonfinite
        step = _line_search(model, tracker, x, e, gtd, d, noise)
        walled = walled + 1 if tracker.nonfinite > nonfinite else 0
        if walled >= 3:
            # three line searches in a row met a non-finite region: that, not
            # the float floor, is what stops the solve (_finish says so)
            return "stopped: trial steps gave a non-finite energy or gradient"
        if step is None:
            if S:  # the memory misled: forget it and try the steepest descent
                S.clear()
                Y.clear()
                continue
            return (f"stopped: along the steepest descent no step lowers the energy, nor, within its float "
                    f"resolution ({noise:.1e}), the slope (gradient RMS above gtol)")
        x1, e1, g1 = step
        s, y = (x1 - x).reshape(-1), (g1 - g).reshape(-1)
        sy = float(s @ y)
        if sy > CURVATURE_RTOL * float(s.norm() * y.norm()):
            S.append(s)
            Y.append(y)
            if len(S) > history_size:
                del S[0], Y[0]
        x, e, g = x1, e1, g1
        count["iters"] += 1
        history.append(tracker.best_e)
        if callback is not None:
            callback(IterationInfo(count["iters"], tracker.best_e, float(grad_rms(tracker.best_g)),
                                   time.perf_counter() - t0, tracker.evals))
        since = 0 if tracker.best_q is not last else since + 1
        last = tracker.best_q
        if since >= STALL_ITERATIONS:
            return f"stopped: no better state in {STALL_ITERATIONS} iterations (gradient RMS above gtol)"
    return f"reached max_iter={max_iter} (gradient RMS above gtol)"


def _direction(g, S, Y):
    """The L-BFGS direction ``-H g`` from the pairs ``(s, y)`` (two-loop
    recursion, initial ``H = s·y / y·y`` of the latest pair). Without pairs:
    the steepest descent, scaled so that no angle changes by more than 0.01
    rad at the unit step (the line search's secant then finds the length)."""
    q = g.reshape(-1).clone()
    if not S:
        return (-min(1.0, POLISH_FIRST_STEP / max(float(q.abs().max()), 1e-300)) * q).reshape(g.shape)
    alphas = []
    for s, y in zip(reversed(S), reversed(Y)):
        a = float(s @ q) / float(s @ y)
        q -= a * y
        alphas.append(a)
    q *= float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1])
    for (s, y), a in zip(zip(S, Y), reversed(alphas)):
        b = float(y @ q) / float(s @ y)
        q += (a - b) * s
    return (-q).reshape(g.shape)


def _line_search(model, tracker, x, e, gtd, d, noise, c1=1e-4, c2=0.9, up=0.8, max_trials=30):
    """A step ``t`` along ``d`` from ``x`` (energy ``e``, slope ``gtd < 0``):
    the slope at ``x + t d`` in ``[c2 gtd, up |gtd|]`` and the energy either
    below ``e + c1 t gtd`` or within ``noise`` of ``e`` (module docstring).
    Brackets by doubling and shrinks by the secant of the slope (bisection
    where a slope is missing: a non-finite trial shrinks to a tenth).
    Returns ``(x_t, e_t, g_t)``, or None when no trial passes."""
    t, lo, hi = 1.0, 0.0, math.inf
    d_lo, d_hi = gtd, None
    for _ in range(max_trials):
        xt = x + t * d
        et, gt = model.energy_and_grad(xt)
        tracker.record(xt, et, gt)  # raises _Converged at gtol or time_limit
        ft = float(et)
        if not (math.isfinite(ft) and _usable(gt)):
            hi, d_hi = t, None
        else:
            slope = float((gt * d).sum())
            if slope > -up * gtd or not (ft <= e + c1 * t * gtd or ft <= e + noise):
                hi, d_hi = t, slope
            elif slope < c2 * gtd:
                lo, d_lo = t, slope
            else:
                return xt, ft, gt
        if hi == math.inf:
            t *= 4.0
            continue
        width = hi - lo
        if width <= 4 * torch.finfo(x.dtype).eps * hi:
            return None
        if d_hi is None:
            t = lo + 0.1 * width
        elif d_hi > 0 > d_lo:
            t = min(max(lo - d_lo * width / (d_hi - d_lo), lo + 0.1 * width), hi - 0.1 * width)
        else:
            t = lo + 0.5 * width
    return None
