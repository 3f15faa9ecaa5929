"""Trust-region Newton-Krylov (Steihaug-Toint CG) on Hessian-vector products.

No Hessian is assembled. Each step builds the gradient graph once at the
current state (:class:`~.operators.HessianOperator`) and solves the Newton
system ``H p = -g`` inexactly by conjugate gradients preconditioned by the
per-filament blocks (:class:`~.operators.BlockPreconditioner`), inside a
trust region measured in the preconditioner's norm. CG stops at the trust
region's edge, on a direction of negative curvature (followed to the edge:
a saddle is left downhill), or when the residual has fallen by the forcing
factor ``eta = min(0.5, sqrt(|g| / |g_0|))`` (superlinear convergence near
a minimum). A step is taken when the energy falls by at least a tenth of
the model's prediction; the radius grows after good steps and shrinks
after bad ones.

Cost per step: one graph, and as many products as CG iterations (a number
that does not grow with n; docs/solvers.md, "Scale"), each about one
gradient evaluation. The blocks are formed from ``colours x 2n`` batched
products; they are a preconditioner, so they are reused while they work and
formed again when CG starts to need more than twice the iterations it took
just after they were formed, or every ``refresh`` steps.

The solver is written as jax-md writes its minimisers: a state
(:class:`KrylovState`), :func:`init` and :func:`step`; :func:`newton_krylov`
is the loop around them, with the time limit checked inside CG and inside
the preconditioner's products, so a limit holds to within one product.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import torch

from ._track import _attach_partial, _Converged, _finish, _Tracker, accepted_step
from .memory import MemoryGuard, MemoryLimitError, refuse_if_over
from .hessian import GRAPH_ARRAYS
from .operators import BlockPreconditioner, HessianOperator
from .result import IterationInfo, grad_rms


@dataclass
class KrylovState:
    """Everything one Newton-Krylov step carries to the next. ``op`` holds the
    gradient graph at ``q`` (its energy and gradient are the state's)."""

    q: torch.Tensor
    op: HessianOperator
    radius: float             # trust radius, in the preconditioner's norm
    prec: BlockPreconditioner
    g0_norm: float
    iteration: int = 0
    products: int = 0         # Hessian-vector products of the steps (the blocks count their own)
    cg_after_update: int = 0  # CG iterations of the first step after the blocks were formed
    steps_since_update: int = 0
    rejected: int = 0         # steps in a row that did not lower the energy

    @property
    def e(self) -> float:
        return float(self.op.energy)

    @property
    def g(self) -> torch.Tensor:
        return self.op.gradient


def init(model, op: HessianOperator, *, deadline: float | None = None) -> KrylovState:
    """The first state at ``op``'s point: the blocks there, and a trust radius
    of one preconditioned gradient step."""
    prec = BlockPreconditioner(model)
    prec.update(op._q.detach(), deadline)
    g = op.gradient
    radius = math.sqrt(max(float((g * prec.apply(g)).sum()), 0.0)) or 1.0
    return KrylovState(q=op._q.detach().clone(), op=op, radius=radius, prec=prec, g0_norm=float(g.norm()) or 1.0)


def steihaug_cg(op: HessianOperator, prec: BlockPreconditioner, g: torch.Tensor, radius: float, tol: float,
                max_iter: int, deadline: float | None = None):
    """Approximately minimise ``m(p) = g.p + p.H p / 2`` over ``|p|_M <= radius``.

    Returns ``(p, iterations, how)`` with ``how`` one of ``"converged"``,
    ``"boundary"``, ``"negative curvature"`` or ``"max_iter"``. The M-norms of
    the iterates follow the recurrences of Conn, Gould & Toint (Trust-Region
    Methods, §7.5), so the preconditioner is only ever applied as ``M^-1``.
    """
    p = torch.zeros_like(g)
    r = g.clone()
    z = prec.apply(r)
    d = -z
    rz = float((r * z).sum())
    pMp, pMd, dMd = 0.0, 0.0, rz
    if math.sqrt(float((r * r).sum())) <= tol:
        return p, 0, "converged"
    for j in range(1, max_iter + 1):
        if deadline is not None and time.perf_counter() > deadline:
            raise TimeoutError("time limit reached inside conjugate gradients")
        Hd = op.matvec(d)
        dHd = float((d * Hd).sum())
        if dHd <= 0:
            return p + _to_boundary(pMp, pMd, dMd, radius) * d, j, "negative curvature"
        alpha = rz / dHd
        pMp_next = pMp + 2 * alpha * pMd + alpha * alpha * dMd
        if pMp_next >= radius * radius:
            return p + _to_boundary(pMp, pMd, dMd, radius) * d, j, "boundary"
        p = p + alpha * d
        r = r + alpha * Hd
        if math.sqrt(float((r * r).sum())) <= tol:
            return p, j, "converged"
        z = prec.apply(r)
        rz_next = float((r * z).sum())
        beta = rz_next / rz
        rz = rz_next
        pMp = pMp_next
        pMd = beta * (pMd + alpha * dMd)
        dMd = rz + beta * beta * dMd
        d = -z + beta * d
    return p, max_iter, "max_iter"


def _to_boundary(pMp, pMd, dMd, radius) -> float:
    """The ``tau >= 0`` with ``|p + tau d|_M = radius``."""
    disc = max(pMd * pMd + dMd * (radius * radius - pMp), 0.0)
    return (-pMd + math.sqrt(disc)) / max(dMd, 1e-300)


def step(model, s: KrylovState, *, tracker: _Tracker, max_step: float, max_cg: int, refresh: int,
         deadline: float | None) -> KrylovState:
    """One Newton-Krylov iteration from ``s`` (in place); raises ``_Converged`` at gtol or the time limit.

    The trial point is evaluated by building its gradient graph: if the step
    is taken, that graph is the next step's Hessian operator."""
    s.iteration += 1
    g = s.g
    gnorm = float(g.norm())
    eta = min(0.5, math.sqrt(gnorm / s.g0_norm))
    tol = max(eta * gnorm, 0.1 * tracker.gtol * math.sqrt(g.numel()))
    p, its, how = steihaug_cg(s.op, s.prec, g, s.radius, tol, max_cg, deadline)
    big = float(p.abs().max())
    if big > max_step:
        p = p * (max_step / big)
    pred = -(float((g * p).sum()) + 0.5 * float((p * s.op.matvec(p)).sum()))
    s.products += its + 1
    trial = HessianOperator(model, s.q + p)
    ratio = accepted_step(s.e, float(trial.energy), trial.gradient, gnorm, pred, g.dtype)
    if ratio is None:
        if math.isfinite(float(trial.energy)) and bool(torch.isfinite(trial.gradient).all()):
            tracker.evals += 1
        else:
            tracker.reject()
        s.rejected += 1
        s.radius *= 0.25
        return s
    s.q, s.op, s.rejected = s.q + p, trial, 0
    if ratio > 0.75 and how in ("boundary", "negative curvature"):
        s.radius *= 2.0
    elif ratio < 0.25:
        s.radius *= 0.25
    s.steps_since_update += 1
    if s.steps_since_update == 1:
        s.cg_after_update = max(its, 1)
    if s.steps_since_update >= refresh or (its > 2 * s.cg_after_update and its > 20):
        s.prec.update(s.q, deadline)
        s.steps_since_update = 0
    tracker.record(s.q, trial.energy, trial.gradient)  # raises _Converged at gtol
    return s


def memory_estimate(model) -> float:
    """Bytes a Newton-Krylov solve of one scene holds beyond the model: the
    blocks with their eigenvectors and the lifted congruence's two arrays
    (``F (2n)^2`` numbers, 8 of them), and a few Hessian graphs and CG
    vectors (``N`` numbers each). Linear in ``F`` at fixed ``n``."""
    F, n = model.lattice.num_filaments, model.lattice.n
    item = torch.finfo(model.dtype).bits // 8
    return float(item * (8 * F * (2 * n) ** 2 + 4 * GRAPH_ARRAYS * 2 * F * n))


def newton_krylov(model, q0, *, gtol: float, max_iter: int, time_limit: float | None, callback: Callable | None,
                  on_nonfinite: str, max_step: float = 0.5, max_cg: int = 500, refresh: int = 10,
                  memory_limit: float | None = None, **_):
    """Minimise one scene of ``model`` from ``q0`` (2, F, n) by trust-region Newton-Krylov.

    ``max_step``: the largest change of any angle in one step (radians).
    ``max_cg``: the CG iterations of one step. ``refresh``: form the blocks
    again at least every ``refresh`` accepted steps. ``memory_limit``: bytes
    of resident memory the process may reach (:mod:`.memory`).
    Returns a :class:`~torchbundle.solvers.result.Result` with ``method="newton_krylov"``; the last
    preconditioner rides on ``result._preconditioner`` for the certificate.
    """
    t0 = time.perf_counter()
    tracker = _Tracker(gtol, time_limit, t0)
    deadline = None if time_limit is None else t0 + time_limit
    guard = MemoryGuard(memory_limit)
    history: list = []
    converged, message, s, limited = False, "", None, False
    rejected_max = 30
    try:
        op = HessianOperator(model, q0.detach())
        tracker.record(q0, op.energy, op.gradient)  # raises _Converged at once if q0 is converged already
        if not (math.isfinite(float(op.energy)) and bool(torch.isfinite(op.gradient).all())):
            return _finish(model, tracker, q0, False, 0, t0, "non-finite start", "newton_krylov", history,
                           on_nonfinite)
        refuse_if_over(memory_estimate(model), memory_limit, "newton_krylov")
        s = init(model, op, deadline=deadline)
        while s.iteration < max_iter:
            guard.check()
            step(model, s, tracker=tracker, max_step=max_step, max_cg=max_cg, refresh=refresh, deadline=deadline)
            history.append(tracker.best_e)
            if callback is not None:
                callback(IterationInfo(s.iteration, tracker.best_e, float(grad_rms(tracker.best_g)),
                                       time.perf_counter() - t0, tracker.evals))
            if s.rejected >= rejected_max:
                message = "stopped: no Newton-Krylov step lowers the energy or the gradient (gradient RMS above gtol)"
                break
        else:
            message = f"reached max_iter={max_iter} (gradient RMS above gtol)"
    except _Converged:
        converged = not tracker.timed_out
        message = "converged: gradient RMS <= gtol" if converged else f"reached time_limit={time_limit}s"
    except TimeoutError as exc:
        tracker.timed_out = True
        message = f"reached time_limit={time_limit}s ({exc})"
    except MemoryLimitError as exc:
        message, limited = f"stopped: {exc}", True
    except KeyboardInterrupt as exc:
        _attach_partial(exc, model, tracker, q0, 0 if s is None else s.iteration, t0, "newton_krylov", history)
        raise
    it = 0 if s is None else s.iteration
    res = _finish(model, tracker, q0, converged, it, t0, message, "newton_krylov", history, on_nonfinite,
                  hit_max_iter=it >= max_iter or limited)
    res._preconditioner = None if s is None else s.prec
    res.stats = {} if s is None else dict(cg_iterations=s.products - it, preconditioner_updates=s.prec.updates,
                                          products=s.prec.products + s.products, colours=s.prec.colours)
    return res
