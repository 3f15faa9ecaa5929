"""The batched L-BFGS as it was before the performance work (commit 5f5ed97), kept
for the benchmark that measures the changes (batched_bench.py).

A batched L-BFGS: S independent scenes solved together, one evaluation of
the model per step for all of them.

Each scene has its own L-BFGS history, step length (Armijo backtracking with
quadratic interpolation) and convergence test; a converged or stalled scene
stops moving while the others go on. The scenes are never coupled: this is
not a minimisation of the summed energy with one shared line search.
"""
from __future__ import annotations

import math
import time

import torch

from torchbundle.solvers import IterationInfo, NonFiniteError, Result

STATUS = {0: "running", 1: "converged", 2: "stalled (no decrease; gradient RMS above gtol)", 3: "reached max_iter",
          4: "non-finite at the initial state", 5: "reached time_limit",
          6: "stopped: trial steps beyond the best state gave a non-finite energy or gradient (best finite state kept)"}


def _two_loop(g, Sh, Yh, rho, ptr, cnt, gamma0):
    """L-BFGS direction ``-H g`` per scene from ring buffers (m, S, N)."""
    m, S = Sh.shape[0], g.shape[0]
    ar = torch.arange(S, device=g.device)
    qv = g.clone()
    saved = []
    for j in range(m):
        idx = (ptr - 1 - j) % m
        valid = (j < cnt).to(g.dtype)
        s_j, y_j, r_j = Sh[idx, ar], Yh[idx, ar], rho[idx, ar] * valid
        a = r_j * (s_j * qv).sum(1)
        qv = qv - a[:, None] * y_j
        saved.append((a, s_j, y_j, r_j))
    newest = (ptr - 1) % m
    s_n, y_n = Sh[newest, ar], Yh[newest, ar]
    yy = (y_n * y_n).sum(1)
    gamma = torch.where((cnt > 0) & (yy > 0), (s_n * y_n).sum(1) / torch.where(yy > 0, yy, torch.ones_like(yy)),
                        gamma0)
    r = gamma[:, None] * qv
    for a, s_j, y_j, r_j in reversed(saved):
        b = r_j * (y_j * r).sum(1)
        r = r + s_j * (a - b)[:, None]
    return -r


def batched_lbfgs(model, q0, *, gtol=1e-5, max_iter=10000, time_limit=None, history_size=10, callback=None,
                  on_nonfinite="raise", c1=1e-4, max_backtracks=40,
                  patience=30) -> Result:
    """Minimise each scene of ``q0`` (S, 2, F, n) independently. See :func:`torchbundle.minimize`."""
    t0 = time.perf_counter()
    shape = q0.shape
    S = shape[0]
    N = q0[0].numel()
    dev, dt = q0.device, q0.dtype

    def fg(xf):
        e, g = model.energy_and_grad(xf.reshape(shape))
        return e.reshape(S), g.reshape(S, N)

    x = q0.detach().clone().reshape(S, N)
    f, g = fg(x)
    evals = 1
    finite = torch.isfinite(f) & torch.isfinite(g).all(1)
    status = torch.zeros(S, dtype=torch.long, device=dev)
    status[~finite] = 4
    rms = torch.sqrt((g * g).mean(1))
    status[finite & (rms <= gtol)] = 1
    m = history_size
    Sh = torch.zeros(m, S, N, dtype=dt, device=dev)
    Yh = torch.zeros_like(Sh)
    rho = torch.zeros(m, S, dtype=dt, device=dev)
    ptr = torch.zeros(S, dtype=torch.long, device=dev)
    cnt = torch.zeros(S, dtype=torch.long, device=dev)
    iters = torch.zeros(S, dtype=torch.long, device=dev)
    flat = torch.zeros(S, dtype=torch.long, device=dev)
    blocked = torch.zeros(S, dtype=torch.long, device=dev)  # non-finite trials since the last real decrease
    ar = torch.arange(S, device=dev)
    history = [[float(v)] for v in f]
    tiny = torch.finfo(dt).tiny
    it = 0
    while it < max_iter:
        active = status == 0
        if not bool(active.any()):
            break
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            status[active] = 5
            break
        it += 1
        gmax = g.abs().amax(1).clamp_min(tiny)
        gamma0 = torch.clamp(0.1 / gmax, max=1.0)
        d = _two_loop(g, Sh, Yh, rho, ptr, cnt, gamma0)
        gd = (g * d).sum(1)
        bad = active & ~(gd < 0)
        if bool(bad.any()):  # not a descent direction: restart from steepest descent
            cnt[bad] = 0
            d[bad] = -gamma0[bad, None] * g[bad]
            gd = (g * d).sum(1)
        d = torch.where(active[:, None], d, torch.zeros_like(d))
        alpha = torch.ones(S, dtype=dt, device=dev)
        pending = active.clone()
        x_new, f_new, g_new = x.clone(), f.clone(), g.clone()
        for _ in range(max_backtracks):
            xt = torch.where(pending[:, None], x + alpha[:, None] * d, x_new)
            ft, gt = fg(xt)
            evals += 1
            fin = torch.isfinite(ft) & torch.isfinite(gt).all(1)
            blocked += (pending & ~fin).long()
            ok = pending & fin & (ft <= f + c1 * alpha * gd)
            x_new[ok], f_new[ok], g_new[ok] = xt[ok], ft[ok], gt[ok]
            pending = pending & ~ok
            if not bool(pending.any()):
                break
            # Quadratic interpolation of the backtrack, kept in [0.1, 0.5] of the step.
            denom = 2 * (ft - f - gd * alpha)
            interp = -gd * alpha ** 2 / torch.where(denom > 0, denom, torch.ones_like(denom))
            interp = torch.where(fin & (denom > 0), interp, 0.1 * alpha)
            alpha = torch.where(pending, torch.clamp(interp, 0.1 * alpha, 0.5 * alpha), alpha)
        moved = active & ~pending
        failed = active & pending
        # A failed line search resets the memory once; a failed steepest step ends the scene.
        status[failed & (cnt == 0)] = 2
        cnt[failed] = 0
        s = x_new - x
        y = g_new - g
        sy = (s * y).sum(1)
        store = moved & (sy > 1e-12 * torch.sqrt((s * s).sum(1) * (y * y).sum(1)))
        if bool(store.any()):
            idx = ptr[store]
            Sh[idx, ar[store]] = s[store]
            Yh[idx, ar[store]] = y[store]
            rho[idx, ar[store]] = 1.0 / sy[store]
            ptr[store] = (ptr[store] + 1) % m
            cnt[store] = torch.clamp(cnt[store] + 1, max=m)
        # At the floor of the arithmetic the steps stop lowering the energy:
        # a scene with no real decrease for `patience` steps has stalled.
        progress = f - f_new > 1e-14 * f.abs().clamp_min(1.0)
        flat = torch.where(moved & ~progress, flat + 1, torch.zeros_like(flat))
        blocked = torch.where(moved & progress, torch.zeros_like(blocked), blocked)
        status[(status == 0) & (flat >= patience)] = 2
        x, f, g = x_new, f_new, g_new
        iters[moved] += 1
        rms = torch.sqrt((g * g).mean(1))
        status[moved & (rms <= gtol)] = 1
        status[(status == 0) & (iters >= max_iter)] = 3
        for sidx in torch.nonzero(moved).flatten().tolist():
            history[sidx].append(float(f[sidx]))
        if callback is not None:
            callback(IterationInfo(it, f.detach().clone(), rms.detach().clone(), time.perf_counter() - t0, evals))
    status[status == 0] = 3
    status[(status == 2) & (blocked > 0)] = 6
    q = x.reshape(shape)
    with torch.no_grad():
        energies = {k: v.detach().expand(S).clone() for k, v in model.energies(q).items()}
    counts = {STATUS[k]: int((status == k).sum()) for k in STATUS if int((status == k).sum())}
    message = "; ".join(f"{v}/{S} {k}" for k, v in counts.items())
    res = Result(q=q, energy=f.detach(), energies=energies, grad_rms=rms.detach(), converged=status == 1,
                 iterations=iters, evaluations=evals, wall_time=time.perf_counter() - t0, message=message,
                 method="batched", history=history)
    res.reasons = [STATUS[int(v)] for v in status]
    if bool((status == 4).any()) and on_nonfinite == "raise":
        raise NonFiniteError(f"{int((status == 4).sum())} scene(s) have a non-finite energy or gradient at the "
                             f"initial state (check the loads and q0)", res)
    if bool((status == 6).any()) and on_nonfinite == "raise":
        raise NonFiniteError(f"{int((status == 6).sum())} scene(s) stopped because trial steps gave a non-finite "
                             f"energy or gradient; the best finite states are kept in .result (check custom terms, "
                             f"the loads, and float32 overflow)", res)
    return res
