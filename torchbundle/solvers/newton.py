"""Damped Newton on the exact sparse Hessian (:mod:`.hessian`).

Each iteration assembles the Hessian ``H`` at the current state, factors
``H + mu I`` with diagonal pivots (:func:`~.hessian.symmetric_factor`, whose
pivots give the inertia), and takes the step ``p = -(H + mu I)^-1 g``.
``mu`` is the Levenberg-Marquardt damping of a trust region: zero while the
full Newton step is accepted, raised until ``H + mu I`` is positive definite
and the step lowers the energy, lowered again after good steps. Far from a
minimum this is a regularised descent; near one it is Newton's method, with
quadratic convergence.

Acceptance: a step is taken when the energy falls by at least a tenth of
the quadratic model's prediction. Where that fall is below the arithmetic's
resolution of the energy (float32 near a minimum: ``|E| eps``), the energy
cannot judge a step, and the gradient does: the step is taken when it
lowers the gradient norm. That is what lets a float32 solve reach the
float32 minimum instead of stopping where its energies stop changing.
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np
import torch

from ._track import _attach_partial, _Converged, _finish, _Tracker, accepted_step
from .hessian import Factor, HessianAssembler, filament_graph
from .memory import MemoryLimitError, refuse_if_over
from .result import IterationInfo, grad_rms


def newton(model, q0, *, gtol: float, max_iter: int, time_limit: float | None, callback: Callable | None,
           on_nonfinite: str, max_step: float = 0.5, assembler: HessianAssembler | None = None,
           memory_limit: float | None = None, **_):
    """Minimise one scene of ``model`` from ``q0`` (2, F, n) by damped Newton.

    ``max_step``: the largest change of any angle in one step (radians); a
    longer Newton step is scaled down to it.
    Returns a :class:`~torchbundle.solvers.result.Result` with ``method="newton"``;
    the assembler (with the last Hessian) is left on ``result._assembler``.
    """
    t0 = time.perf_counter()
    tracker = _Tracker(gtol, time_limit, t0)
    if assembler is None:
        try:
            refuse_if_over(memory_estimate(model), memory_limit, "newton (the assembled Hessian)")
        except MemoryLimitError as exc:
            e, g = model.energy_and_grad(q0)
            tracker.record(q0, e.detach(), g.detach())
            return _finish(model, tracker, q0, False, 0, t0, f"stopped: {exc}", "newton", [], on_nonfinite,
                           hit_max_iter=True)
    asm = assembler if assembler is not None else HessianAssembler(model)
    asm.deadline = None if time_limit is None else t0 + time_limit  # the assembly stops at the limit too
    dt, dev = model.dtype, model.device
    shape = tuple(q0.shape)
    N = int(np.prod(shape))
    history: list = []
    q = q0.detach().clone()
    it = 0
    mu = 0.0
    radius = max_step  # trust radius: the largest angle change of a step
    converged, message = False, ""
    H = None

    def evaluate(x):
        e, g = model.energy_and_grad(x)
        return e.detach(), g.detach()

    try:
        e, g = evaluate(q)
        tracker.record(q, e, g)  # raises _Converged at once if q0 is already converged
        if not (math.isfinite(float(e)) and bool(torch.isfinite(g).all())):
            return _finish(model, tracker, q0, False, 0, t0, "non-finite start", "newton", history, on_nonfinite)
        while it < max_iter:
            it += 1
            H = asm.assemble(q)
            diag = np.abs(H.diagonal())
            mu_floor = max(1e-10 * float(diag.max() if diag.size else 1.0), 1e-300)
            gn = g.reshape(-1).cpu().numpy().astype(np.float64)
            e0 = float(e)
            g_norm = float(np.linalg.norm(gn))
            accepted = False
            Hd = H.toarray() if N <= 4000 else None
            curv = None  # (lowest eigenvalue, its vector) once H is found indefinite
            for _ in range(60):
                # a floor on the damping: along a zero mode (a buckled filament
                # turning about its axis) an undamped step would amplify noise
                fac = Factor(H, max(mu, 1e-9 * float(diag.max() if diag.size else 1.0)), dense=Hd)
                if not fac.pd:
                    if curv is None:
                        curv = _lowest(H, Hd)
                        if curv[0] < 0:
                            mu = max(mu, -1.1 * curv[0] + mu_floor * 1e3)
                            continue
                    mu = max(4.0 * mu, mu_floor * 1e3)
                    continue
                p = -fac.solve(gn)
                big = float(np.abs(p).max())
                if big > radius:
                    p *= radius / big
                if curv is not None and curv[0] < 0:
                    # the hard case of a trust region: along the direction of
                    # negative curvature too, downhill, half the trust radius
                    v = curv[1]
                    p = p + (-1.0 if float(gn @ v) > 0 else 1.0) * 0.5 * radius * v / float(np.abs(v).max())
                pred = -(gn @ p + 0.5 * p @ (H @ p))
                pt = torch.as_tensor(p.reshape(shape), dtype=dt, device=dev)
                e1, g1 = evaluate(q + pt)
                tracker.evals += 1
                ratio = accepted_step(e0, float(e1), g1, g_norm, pred, dt)
                if ratio is not None:
                    accepted = True
                    q, e, g = q + pt, e1, g1
                    if ratio > 0.5:
                        mu = 0.0 if mu <= mu_floor * 1e3 else mu / 8.0
                        radius = min(2.0 * radius, max_step)
                    tracker.evals -= 1  # counted again by record
                    tracker.record(q, e, g)  # raises _Converged below gtol
                    break
                mu = max(4.0 * mu, mu_floor * 1e3)
                radius /= 4.0
            history.append(tracker.best_e)
            if callback is not None:
                callback(IterationInfo(it, tracker.best_e, float(grad_rms(tracker.best_g)), time.perf_counter() - t0,
                                       tracker.evals))
            if not accepted:
                message = "stopped: no Newton step lowers the energy or the gradient (gradient RMS above gtol)"
                break
        else:
            message = f"reached max_iter={max_iter} (gradient RMS above gtol)"
    except _Converged:
        converged = not tracker.timed_out
        message = "converged: gradient RMS <= gtol" if converged else f"reached time_limit={time_limit}s"
    except TimeoutError as exc:
        tracker.timed_out = True
        message = f"reached time_limit={time_limit}s ({exc})"
    except KeyboardInterrupt as exc:
        _attach_partial(exc, model, tracker, q0, it, t0, "newton", history)
        raise
    res = _finish(model, tracker, q0, converged, it, t0, message, "newton", history, on_nonfinite,
                  hit_max_iter=it >= max_iter)
    asm.deadline = None  # the certificate that reuses the assembler keeps its own clock
    res._assembler = asm
    return res


def memory_estimate(model) -> float:
    """Bytes the assembled Hessian holds at its peak: its ``(2n)^2``-entry
    blocks for each filament and each neighbour, as index arrays, COO, CSR,
    the symmetrised copy and the factor's fill (about 12 numbers an entry)."""
    lat = model.lattice
    nnz = sum(len(a) + 1 for a in filament_graph(lat)) * (2 * lat.n) ** 2
    return 12.0 * 8 * nnz


def _lowest(H, Hd):
    """The lowest eigenvalue of H and its unit eigenvector (float, (N,))."""
    if Hd is not None and H.shape[0] <= 1500:
        w, V = np.linalg.eigh(Hd)
        return float(w[0]), V[:, 0]
    from scipy.sparse.linalg import eigsh

    w, V = eigsh(H, k=1, which="SA", tol=1e-6, maxiter=max(1000, 20 * H.shape[0]))
    return float(w[0]), V[:, 0]
