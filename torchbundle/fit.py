"""Fitting coefficients to observed equilibria: ``tb.fit``.

The parameters ``p`` (a dict of numbers) build a model (``build(p) -> Model``,
one scene or a batch of scenes, e.g. one load per scene); its equilibria
``q*(p)`` give measures ``m(q*)`` (node positions by default) that are compared
with observed targets. ``tb.fit`` minimises the weighted misfit

    Φ(p) = ½ Σ_obs Σ w (m(q*(p)) - target)²

by SciPy's L-BFGS-B over the parameters within their bounds. Each evaluation
re-solves the equilibria warm-started from the previous ones
(Newton steps from the last equilibrium by :func:`torchbundle.implicit.refine`;
where those fail, ``tb.minimize(..., method="scipy")`` and then Newton steps
to a tight gradient), and takes ``∇Φ`` by
the implicit backward (:func:`torchbundle.implicit.attach`): one Hessian solve
per evaluation, whatever the number of parameters.

At the optimum, the standard errors come from the Gauss–Newton approximation
of the misfit, ``cov = s² (JᵀJ)⁻¹`` with ``J = ∂r/∂p`` the Jacobian of the
weighted residuals ``r = √w (m - target)`` (by :func:`torchbundle.implicit.jacobian`:
``dq*/dp`` by one Hessian solve per parameter) and ``s² = |r|²/(M - P)`` the
residual variance (or a given one: with weights ``1/σ²`` pass
``residual_variance=1``).

The parameters are scaled by their starting values inside L-BFGS-B (a
parameter ``p_j`` is optimised as ``p_j / |p0_j|``), and the misfit by its
starting value, so parameters of different magnitudes (B ~ 1e-2, K ~ 1e-4)
and any size of data are treated alike.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
import torch

from .implicit import HessianSolver, NotAMinimumError, attach, detached, jacobian, refine
from .model import Model


@dataclass
class Observation:
    """One set of observed values.

    target: the observed values, a tensor of the measure's shape.
    measure: ``measure(model, q) -> tensor`` of the target's shape, from the
        (batched) equilibrium ``q``; default the node positions
        ``model.positions(q)``, (S, F, n+1, 3) or (F, n+1, 3).
    weight: a number or a tensor broadcastable to the target (e.g. ``1/σ²``).
    """

    target: torch.Tensor
    measure: Callable[[Model, torch.Tensor], torch.Tensor] | None = None
    weight: float | torch.Tensor = 1.0


@dataclass
class FitResult:
    """The outcome of :func:`fit`.

    params: fitted values, name -> float. stderr: their standard errors
    (Gauss–Newton), name -> float. covariance: (P, P) in the order of
    ``names``. misfit: ``Φ`` at the optimum. residual_rms: RMS of the
    weighted residuals. jacobian: (M, P), ``∂r/∂p``. q: the equilibria at the
    optimum. history: one dict per evaluation (params, misfit, gradient,
    inner solver iterations, seconds). success, message, iterations,
    evaluations: from L-BFGS-B.
    """

    params: dict
    stderr: dict
    covariance: np.ndarray
    names: list
    misfit: float
    residual_rms: float
    jacobian: np.ndarray
    q: torch.Tensor
    success: bool
    message: str
    iterations: int
    evaluations: int
    wall_time: float
    history: list = field(default_factory=list)

    def table(self, truth: Mapping[str, float] | None = None) -> str:
        """A plain-text table of the fitted values, standard errors and (given
        the truth) the errors."""
        head = f"{'param':>10} {'fitted':>14} {'stderr':>11}" + (f" {'truth':>12} {'rel.err':>10}" if truth else "")
        rows = [head]
        for k in self.names:
            row = f"{k:>10} {self.params[k]:14.8g} {self.stderr[k]:11.3g}"
            if truth:
                row += f" {truth[k]:12.6g} {(self.params[k] - truth[k]) / truth[k]:10.2e}"
            rows.append(row)
        return "\n".join(rows)


def _observations(observations) -> list[Observation]:
    if isinstance(observations, (Observation, Mapping, torch.Tensor)):
        observations = [observations]
    if not isinstance(observations, Sequence) or not observations:
        raise TypeError("observations must be an Observation, a dict with 'target' (and optional 'measure', "
                        "'weight'), a tensor of target positions, or a non-empty list of those")
    out = []
    for i, o in enumerate(observations):
        if isinstance(o, torch.Tensor):
            o = Observation(o)
        elif isinstance(o, Mapping):
            unknown = sorted(set(o) - {"target", "measure", "weight"})
            if unknown or "target" not in o:
                raise ValueError(f"observations[{i}]: a dict needs 'target' and may have 'measure', 'weight'; "
                                 f"got keys {sorted(o)}")
            o = Observation(**o)
        elif not isinstance(o, Observation):
            raise TypeError(f"observations[{i}] must be an Observation, a dict or a tensor, got {type(o).__name__}")
        if not isinstance(o.target, torch.Tensor):
            raise TypeError(f"observations[{i}].target must be a tensor, got {type(o.target).__name__}")
        if not bool(torch.isfinite(o.target).all()):
            raise ValueError(f"observations[{i}].target must be finite")
        if o.measure is not None and not callable(o.measure):
            raise TypeError(f"observations[{i}].measure must be a callable (model, q) -> tensor")
        w = torch.as_tensor(o.weight, dtype=torch.float64)
        if not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
            raise ValueError(f"observations[{i}].weight must be finite and >= 0, got {o.weight!r}")
        out.append(o)
    return out


def _residuals(model: Model, q: torch.Tensor, obs: list[Observation]) -> torch.Tensor:
    parts = []
    for i, o in enumerate(obs):
        m = model.positions(q) if o.measure is None else o.measure(model, q)
        target = o.target.to(m.dtype)
        if tuple(m.shape) != tuple(target.shape):
            raise ValueError(f"observations[{i}]: the measure has shape {tuple(m.shape)} but the target "
                             f"{tuple(target.shape)}")
        w = torch.as_tensor(o.weight, dtype=m.dtype, device=m.device)
        parts.append((torch.sqrt(w) * (m - target)).reshape(-1))
    return torch.cat(parts)


def fit(build: Callable[[dict], Model], observations, params0: Mapping[str, float],
        bounds: Mapping[str, tuple] | None = None, *, q0: torch.Tensor | None = None, seed: int = 0,
        gtol: float = 1e-10, solve_kwargs: dict | None = None, newton_steps: int = 3, warm_newton: bool = True,
        implicit_kwargs: dict | None = None, ftol: float = 1e-15, pgtol: float = 1e-12, max_iter: int = 200,
        residual_variance: str | float = "estimate", callback: Callable | None = None) -> FitResult:
    """Fit the parameters of ``build`` to observed equilibria (module docstring).

    Args:
        build: ``build(params) -> Model``; ``params`` maps each name to a 0-dim
            float64 tensor that requires grad: pass it to the terms as a tensor
            (``tb.Bending(p["b"], p["b"])``), or as part of a per-scene one
            (``torch.stack``), never as ``float(...)``.
        observations: an :class:`Observation`, a dict with ``target`` (and
            ``measure``, ``weight``), a tensor of target node positions, or a
            list of those.
        params0: the starting values, name -> number.
        bounds: name -> ``(lo, hi)`` (``None`` for no bound on a side);
            missing names are unbounded. Keep stiffnesses positive.
        q0: the first solve's start; default ``model.initial_state(seed)``
            (one per scene of a batch).
        gtol: the inner solves' final gradient RMS: ``tb.minimize`` (SciPy
            L-BFGS-B to ``solve_kwargs["gtol"]``, default ``max(gtol, 1e-7)``),
            then up to ``newton_steps`` Newton steps to ``gtol``.
        solve_kwargs: arguments to ``tb.minimize`` (default ``method="scipy"``).
        warm_newton: first try Newton steps from the last equilibrium (each
            certified a minimum); fall back to ``tb.minimize`` from it, then
            from the first start, when they fail.
        implicit_kwargs: arguments to :func:`~torchbundle.implicit.attach`
            (``method``, ``nullspace``...).
        ftol, pgtol, max_iter: L-BFGS-B's options, on the misfit scaled by its
            starting value and the parameters scaled by theirs.
        residual_variance: ``"estimate"`` (``|r|²/(M - P)``) or a number.
        callback: called with each history entry.

    Returns:
        :class:`FitResult`.

    Raises:
        RuntimeError: an inner solve did not converge (its parameters named).
    """
    import scipy.optimize

    if not callable(build):
        raise TypeError(f"build must be a callable params -> Model, got {type(build).__name__}")
    if not isinstance(params0, Mapping) or not params0:
        raise TypeError("params0 must be a non-empty dict name -> number")
    names = list(params0)
    p0 = []
    for k in names:
        v = params0[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TypeError(f"params0[{k!r}] must be a finite number, got {v!r}")
        p0.append(float(v))
    p0 = np.array(p0)
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - set(names))
    if unknown:
        raise ValueError(f"bounds: unknown parameter(s) {unknown}; the parameters are {names}")
    scale = np.where(p0 != 0, np.abs(p0), 1.0)
    sb = []
    for j, k in enumerate(names):
        lo, hi = bounds.get(k, (None, None))
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"bounds[{k!r}] must have lo < hi, got ({lo}, {hi})")
        if (lo is not None and p0[j] < lo) or (hi is not None and p0[j] > hi):
            raise ValueError(f"params0[{k!r}] = {p0[j]} is outside its bounds ({lo}, {hi})")
        sb.append((None if lo is None else lo / scale[j], None if hi is None else hi / scale[j]))
    if not (residual_variance == "estimate" or (isinstance(residual_variance, (int, float))
                                                and not isinstance(residual_variance, bool)
                                                and residual_variance > 0)):
        raise ValueError(f"residual_variance must be 'estimate' or a positive number, got {residual_variance!r}")
    obs = _observations(observations)
    solve_kwargs = {"method": "scipy", "max_iter": 20000, "gtol": max(gtol, 1e-7), **(solve_kwargs or {})}
    implicit_kwargs = dict(implicit_kwargs or {})
    solver_kwargs = {k: v for k, v in implicit_kwargs.items() if k != "max_grad_rms"}
    from .solve import minimize

    t0 = time.perf_counter()
    state = {"q": q0, "f0": None, "history": [], "last": None}

    def params_of(x):
        return {k: torch.tensor(float(x[j] * scale[j]), dtype=torch.float64, requires_grad=True)
                for j, k in enumerate(names)}

    def equilibrium(p):
        model = build(p)
        if not isinstance(model, Model):
            raise TypeError(f"build(params) must return a torchbundle Model, got {type(model).__name__}")
        plain = detached(model)
        S = model.batch_size()
        fresh = plain.initial_state(seed if S is None else [seed] * S) if q0 is None else q0
        starts = [fresh] if state["q"] is None else [state["q"], fresh]
        values = {k: float(v.detach()) for k, v in p.items()}
        if state["q"] is not None and warm_newton:
            # Newton from the last equilibrium: quadratic, and certified at every step
            try:
                q, rms = refine(plain, state["q"], steps=newton_steps + 3, gtol=gtol, **solver_kwargs)
                if bool((rms <= 10 * gtol).all()) and bool(torch.isfinite(q).all()):
                    return model, q, 0
            except (NotAMinimumError, RuntimeError):
                pass
        for attempt, start in enumerate(starts):
            res = minimize(plain, start, **solve_kwargs)
            try:
                q, rms = refine(plain, res.q, steps=newton_steps, gtol=gtol, **solver_kwargs)
            except NotAMinimumError as exc:
                # the warm start led to a saddle (the shape changed branch): once more from the first start
                if attempt + 1 < len(starts):
                    continue
                raise RuntimeError(f"fit: the equilibrium at params {values} is not a minimum ({exc})") from exc
            if bool((rms <= 10 * gtol).all()):
                break
            if attempt + 1 == len(starts):
                raise RuntimeError(f"fit: the equilibrium at params {values} did not converge (gradient RMS "
                                   f"{float(rms.max()):.3g} > 10 gtol = {10 * gtol:g} after {newton_steps} Newton "
                                   f"steps: {res.message})")
        its = res.iterations
        return model, q, int(its.sum()) if isinstance(its, torch.Tensor) else int(its)

    def fun(x):
        ts = time.perf_counter()
        p = params_of(x)
        model, q, its = equilibrium(p)
        state["q"] = q
        qa = attach(model, q, **implicit_kwargs)
        r = _residuals(model, qa, obs)
        phi = 0.5 * (r * r).sum()
        # retain_graph: coefficients built from the parameters (loads * p) are nodes of
        # this graph that the Gauss–Newton Jacobian goes through again at the end
        grads = torch.autograd.grad(phi, [p[k] for k in names], allow_unused=True, retain_graph=True)
        g = np.array([0.0 if d is None else float(d) for d in grads])
        f = float(phi.detach())
        if state["f0"] is None:
            state["f0"] = f if f > 0 else 1.0
        entry = {"params": {k: float(x[j] * scale[j]) for j, k in enumerate(names)}, "misfit": f,
                 "gradient": dict(zip(names, g.tolist())), "inner_iterations": its,
                 "seconds": time.perf_counter() - ts}
        state["history"].append(entry)
        state["last"] = (x.copy(), model, q, p)
        if callback is not None:
            callback(entry)
        return f / state["f0"], g * scale / state["f0"]

    opt = scipy.optimize.minimize(fun, p0 / scale, jac=True, method="L-BFGS-B", bounds=sb,
                                  options={"maxiter": max_iter, "ftol": ftol, "gtol": pgtol, "maxcor": 20})
    x = opt.x
    last = state["last"]
    if last is None or not np.array_equal(last[0], x):
        fun(x)
    _, model, q, p = state["last"]
    # Gauss–Newton at the optimum: J = ∂r/∂p = ∂r/∂q dq*/dp + ∂r/∂p (direct)
    ps = [p[k] for k in names]
    solver = HessianSolver(model, q, **solver_kwargs)
    dq = jacobian(model, q, ps, solver=solver)
    with torch.enable_grad():
        qq = q.detach().clone().requires_grad_(True)
        r = _residuals(model, qq, obs)
        w = torch.zeros_like(r, requires_grad=True)
        c = torch.autograd.grad((r * w).sum(), [qq] + ps, create_graph=True, allow_unused=True)
        cols = []
        for j in range(len(names)):
            expr = (c[0] * dq[j]).sum() if c[0] is not None else r.new_zeros(())
            if c[1 + j] is not None:
                expr = expr + c[1 + j]
            (col,) = torch.autograd.grad(expr, w, retain_graph=True, allow_unused=True)
            cols.append(torch.zeros_like(r) if col is None else col)
    J = torch.stack(cols, dim=1).detach().cpu().numpy()
    r = r.detach().cpu().numpy()
    M, P = J.shape
    s2 = float(r @ r) / max(M - P, 1) if residual_variance == "estimate" else float(residual_variance)
    cov = s2 * np.linalg.pinv(J.T @ J)
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    fitted = {k: float(x[j] * scale[j]) for j, k in enumerate(names)}
    return FitResult(params=fitted, stderr=dict(zip(names, se.tolist())), covariance=cov, names=names,
                     misfit=0.5 * float(r @ r), residual_rms=float(np.sqrt((r @ r) / M)), jacobian=J, q=q.detach(),
                     success=bool(opt.success), message=str(opt.message), iterations=int(opt.nit),
                     evaluations=int(opt.nfev), wall_time=time.perf_counter() - t0, history=state["history"])


__all__ = ["fit", "FitResult", "Observation"]
