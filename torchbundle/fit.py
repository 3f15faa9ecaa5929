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

import logging

import numpy as np
import torch

from ._checks import check_number, check_real
from .implicit import HessianSolver, NotAMinimumError, attach, detached, jacobian, refine
from .model import Model

_log = logging.getLogger("torchbundle")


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
    (Gauss–Newton), name -> float; ``inf`` for a parameter the data do not
    determine (its column of J is zero or dependent on others). covariance: (P, P) in the order of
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
        escapes: int = 3, substeps: int = 3, log: bool | Sequence[str] = False, first_step: float = 0.1,
        follow_branch: bool = False,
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
        substeps: where Newton from the last equilibrium fails, Newton along
            the segment from the last parameters in 2, 4, ... ``2**substeps``
            steps (a homotopy on the last equilibrium's branch) before
            ``tb.minimize``.
        escapes: a solve that ends at a saddle is pushed along the negative
            mode (5% of its largest angle) and re-solved, up to this many times.
        follow_branch: after the first solve, only Newton continuation from the
            last equilibrium (``substeps``); a step where it fails is rejected
            (a misfit of 1000x the start's, so the line search steps back)
            instead of re-solved by L-BFGS, which may land on another stable
            branch and make the misfit jump. For multistable scenes.
        first_step: L-BFGS-B's first step (unit length in its variables) is a
            relative change of about this much in the parameters; later steps
            follow the curvature it learns. A large first step can land on a
            bound and stay there.
        log: optimise these parameters (``True``: all) by their logarithm,
            ``log(p / p0)``: a multiplicative step for stiffnesses that span
            decades; their bounds must be positive.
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
        p0.append(check_real(f"params0[{k!r}]", params0[k], "a finite number"))
    p0 = np.array(p0)
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - set(names))
    if unknown:
        raise ValueError(f"bounds: unknown parameter(s) {unknown}; the parameters are {names}")
    first_step = check_number("first_step", first_step, lambda v: v > 0, "a positive number")
    scale = np.where(p0 != 0, np.abs(p0), 1.0)
    if isinstance(log, bool):
        logs = np.array([log] * len(names))
    else:
        bad = sorted(set(log) - set(names))
        if bad:
            raise ValueError(f"log: unknown parameter(s) {bad}; the parameters are {names}")
        logs = np.array([k in set(log) for k in names])
    for j, k in enumerate(names):
        if logs[j] and not p0[j] > 0:
            raise ValueError(f"log: params0[{k!r}] = {p0[j]} must be > 0 to be optimised by its logarithm")

    # L-BFGS-B's first step has unit length in its variables: make that a relative change of
    # first_step in the parameters (log: x = log(p/p0)/first_step; linear: x = p/(|p0| first_step))
    fs = float(first_step)

    def to_p(x):
        x = np.asarray(x) * fs
        return np.where(logs, p0 * np.exp(np.where(logs, x, 0.0)), x * scale)

    def dp_dx(pv):
        return np.where(logs, pv, scale) * fs

    sb = []
    for j, k in enumerate(names):
        lo, hi = bounds.get(k, (None, None))
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"bounds[{k!r}] must have lo < hi, got ({lo}, {hi})")
        if (lo is not None and p0[j] < lo) or (hi is not None and p0[j] > hi):
            raise ValueError(f"params0[{k!r}] = {p0[j]} is outside its bounds ({lo}, {hi})")
        if logs[j]:
            if lo is not None and not lo > 0:
                raise ValueError(f"bounds[{k!r}]: a parameter optimised by its logarithm needs lo > 0, got {lo}")
            sb.append((None if lo is None else math.log(lo / p0[j]) / first_step,
                       None if hi is None else math.log(hi / p0[j]) / first_step))
        else:
            sb.append((None if lo is None else lo / scale[j] / first_step,
                       None if hi is None else hi / scale[j] / first_step))
    if not (isinstance(residual_variance, str) and residual_variance == "estimate"):
        residual_variance = check_number("residual_variance", residual_variance, lambda v: v > 0,
                                         "'estimate' or a positive number")
    obs = _observations(observations)
    solve_kwargs = {"method": "scipy", "max_iter": 20000, "gtol": max(gtol, 1e-7), **(solve_kwargs or {})}
    implicit_kwargs = dict(implicit_kwargs or {})
    solver_kwargs = {k: v for k, v in implicit_kwargs.items() if k != "max_grad_rms"}
    from .solvers import minimize

    t0 = time.perf_counter()
    state = {"q": None, "p": None, "f0": None, "history": [], "last": None}

    def params_of(x):
        pv = to_p(x)
        return {k: torch.tensor(float(pv[j]), dtype=torch.float64, requires_grad=True) for j, k in enumerate(names)}

    def newton(m, q):
        try:
            q, rms = refine(m, q, steps=newton_steps + 3, gtol=gtol, **solver_kwargs)
        except (NotAMinimumError, RuntimeError, torch.linalg.LinAlgError):
            return None
        return q if bool((rms <= 10 * gtol).all()) and bool(torch.isfinite(q).all()) else None

    def continue_newton(plain, p):
        """Newton from the last equilibrium; where that fails, along the segment
        from the last parameters in up to 2**substeps steps (a homotopy that
        stays on the branch of the last equilibrium), each certified."""
        q = newton(plain, state["q"])
        if q is not None or substeps == 0:
            return q
        old = state["p"]
        new = {k: float(v.detach()) for k, v in p.items()}
        for level in range(1, substeps + 1):
            steps = 2 ** level
            qk = state["q"]
            for i in range(1, steps + 1):
                t = i / steps
                mid = {k: torch.tensor(old[k] + t * (new[k] - old[k]), dtype=torch.float64) for k in new}
                qk = newton(plain if i == steps else detached(build(mid)), qk)
                if qk is None:
                    break
            if qk is not None:
                return qk
        return None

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
            q = continue_newton(plain, p)
            if q is not None:
                return model, q, 0
        for attempt, start in enumerate(starts):
            if state["q"] is not None:
                _log.info("fit: Newton from the last equilibrium failed at %s; %s from the %s start", values,
                         solve_kwargs["method"], "last" if attempt == 0 and len(starts) == 2 else "first")
            res = minimize(plain, start, **solve_kwargs)
            qs = res.q
            try:
                for escape in range(escapes + 1):
                    try:
                        q, rms = refine(plain, qs, steps=newton_steps, gtol=gtol, **solver_kwargs)
                        break
                    except NotAMinimumError as exc:
                        # L-BFGS stopped at a saddle: push along the negative mode and re-solve
                        if exc.mode is None or escape == escapes:
                            raise
                        lam = exc.min_eigenvalue.reshape(-1)
                        mode = exc.mode.reshape((-1,) + tuple(qs.shape[-3:]))
                        mode = mode / mode.abs().amax(dim=(-1, -2, -3), keepdim=True)
                        push = 0.05 * (lam < 0).to(mode.dtype)[:, None, None, None] * mode
                        res = minimize(plain, qs + push.reshape(qs.shape), **solve_kwargs)
                        qs = res.q
            except NotAMinimumError as exc:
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
        if follow_branch and state["q"] is not None:
            model = build(p)
            q = continue_newton(detached(model), p)
            if q is None:
                # the step leaves the last equilibrium's branch (or meets an instability):
                # a large misfit makes L-BFGS-B's line search step back
                pv = to_p(x)
                state["history"].append({"params": {k: float(pv[j]) for j, k in enumerate(names)},
                                         "misfit": None, "rejected": True, "seconds": time.perf_counter() - ts})
                _log.info("fit: step to %s rejected (off the branch of the last equilibrium)",
                          state["history"][-1]["params"])
                return 1e3, state["g_last"]
            its = 0
        else:
            model, q, its = equilibrium(p)
        state["q"] = q
        state["p"] = {k: float(v.detach()) for k, v in p.items()}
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
        pv = to_p(x)
        entry = {"params": {k: float(pv[j]) for j, k in enumerate(names)}, "misfit": f,
                 "gradient": dict(zip(names, g.tolist())), "inner_iterations": its,
                 "seconds": time.perf_counter() - ts}
        state["history"].append(entry)
        state["last"] = (x.copy(), model, q, p)
        if callback is not None:
            callback(entry)
        state["g_last"] = g * dp_dx(pv) / state["f0"]
        return f / state["f0"], state["g_last"]

    x0 = np.where(logs, 0.0, p0 / scale / first_step)
    opt = scipy.optimize.minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=sb,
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
    # a parameter the data do not determine (a zero or dependent column of J) has no finite standard error
    _, sv, Vt = np.linalg.svd(J, full_matrices=True)
    sv = np.concatenate([sv, np.zeros(P - len(sv))]) if len(sv) < P else sv
    null = sv <= 1e-10 * (sv.max() if sv.size and sv.max() > 0 else 1.0)
    if null.any():
        undetermined = (np.abs(Vt[null]) > 1e-8).any(axis=0)
        se = np.where(undetermined, np.inf, se)
        cov[undetermined, :] = np.inf
        cov[:, undetermined] = np.inf
    pv = to_p(x)
    fitted = {k: float(pv[j]) for j, k in enumerate(names)}
    return FitResult(params=fitted, stderr=dict(zip(names, se.tolist())), covariance=cov, names=names,
                     misfit=0.5 * float(r @ r), residual_rms=float(np.sqrt((r @ r) / M)), jacobian=J, q=q.detach(),
                     success=bool(opt.success), message=str(opt.message), iterations=int(opt.nit),
                     evaluations=int(opt.nfev), wall_time=time.perf_counter() - t0, history=state["history"])


# -- the recovery study (experiment=fit/recover_material) ---------------------------
RECOVERY_DEFAULTS = {
    "l": 2, "m": 4, "n": 8, "length": 4.0, "radius": 1.0,
    "truth": {"b_int": 0.01, "b_ext": 0.1, "k": 0.07},
    "fixed": {"c1": 1e-3, "c2": 4.0, "c3": 100.0},
    # (N_x, N_p) of each scene: radial pinches only (no buckling on the way)
    "loads": [[0.0, 0.04], [0.0, 0.08], [0.0, 0.12]],
    "noise": 0.01, "start_factor": 2.0, "bound_factor": 4.0, "seed": 0, "gtol": 1e-10,
}


def recovery_builder(l: int, m: int, n: int, length: float, radius: float, fixed: Mapping, loads) -> Callable:
    """``params -> Model``: an axisymmetric bundle, ``Bending(b_int, b_ext)``,
    ``Springs(k)``, ``NonOverlap(c1, c2)``, clamped + pinned (``c3``), one scene
    per ``(N_x, N_p)`` of ``loads`` (axial load and radial pinch). A name of
    ``params`` overrides the same name of ``fixed``."""
    from .boundary import Clamped, Pinned
    from .energy import AxialLoad, Bending, NonOverlap, RadialPinchLoad, Springs
    from .lattice import AxisymmetricLattice

    ld = torch.as_tensor(loads, dtype=torch.float64).reshape(-1, 2)

    def build(p):
        c = {**fixed, **p}
        lat = AxisymmetricLattice(l, m, n, length, radius=radius)
        return Model(lat, [Bending(c["b_int"], c["b_ext"]), Springs(c["k"]), NonOverlap(c["c1"], c["c2"]),
                           AxialLoad(ld[:, 0]), RadialPinchLoad(ld[:, 1])], [Clamped(c["c3"]), Pinned(c["c3"])])

    return build


def angles_from_positions(x: torch.Tensor) -> torch.Tensor:
    """Edge angles ``q`` (..., 2, F, n) whose tangents point along the edges
    of node positions ``x`` (..., F, n+1, 3): ``θ = atan2(t_y, t_x)``,
    ``φ = asin(t_z)``. A start for the solves on the branch of an observed
    shape (the nodes need not be ``r`` apart: only directions are used)."""
    d = x[..., 1:, :] - x[..., :-1, :]
    t = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True)
    return torch.stack((torch.atan2(t[..., 1], t[..., 0]), torch.asin(t[..., 2].clamp(-1, 1))), dim=-3)


def recover_material(outdir=None, **params) -> dict:
    """Synthetic recovery: node positions of the bundle of
    :func:`recovery_builder` under ``loads`` at the ``truth`` parameters,
    with Gaussian noise of ``noise × radius`` on every free node coordinate,
    fitted by :func:`fit` from ``start_factor × truth`` (bounds
    ``truth / bound_factor .. truth × bound_factor``); its first solve starts
    from the angles of the observed nodes. Returns the record
    (fitted values, errors against the truth, standard errors, the error in
    standard errors, history); with ``outdir``, writes
    ``recover_material.json`` and ``recover_material.png``."""
    unknown = sorted(set(params) - set(RECOVERY_DEFAULTS))
    if unknown:
        raise ValueError(f"params: unknown key(s) {unknown}; recover_material takes {sorted(RECOVERY_DEFAULTS)}")
    p = {**RECOVERY_DEFAULTS, **params}
    truth = {k: float(v) for k, v in dict(p["truth"]).items()}
    fixed = {k: float(v) for k, v in dict(p["fixed"]).items()}
    build = recovery_builder(int(p["l"]), int(p["m"]), int(p["n"]), float(p["length"]), float(p["radius"]), fixed,
                             p["loads"])
    t0 = time.perf_counter()
    true_model = build({k: torch.tensor(v, dtype=torch.float64) for k, v in truth.items()})
    S = true_model.batch_size()
    from .solvers import minimize

    res = minimize(true_model, true_model.initial_state([int(p["seed"])] * S), method="scipy", gtol=1e-8,
                   max_iter=20000)
    q_true, rms = refine(true_model, res.q, steps=6, gtol=float(p["gtol"]))
    x_true = true_model.positions(q_true)[..., 1:, :].detach()  # nodes 1..n (node 0 is fixed)
    gen = torch.Generator().manual_seed(int(p["seed"]))
    sigma = float(p["noise"]) * float(p["radius"])
    target = x_true + sigma * torch.randn(x_true.shape, dtype=torch.float64, generator=gen)
    obs = Observation(target, measure=lambda model, q: model.positions(q)[..., 1:, :])
    start = {k: float(p["start_factor"]) * v for k, v in truth.items()}
    bf = float(p["bound_factor"])
    bounds = {k: (v / bf, v * bf) for k, v in truth.items()}
    # the first solve starts from the angles of the observed (noisy) nodes, so that the fit
    # follows the observed branch (a random start can settle on another stable state)
    base = true_model.lattice.base[:, None, :].expand(target.shape[:-2] + (1, 3))
    q_obs = angles_from_positions(torch.cat((base, target), dim=-2))
    result = fit(build, obs, start, bounds, gtol=float(p["gtol"]), q0=q_obs, log=True, follow_branch=True,
                 callback=lambda e: _log.info("fit evaluation: misfit %.6g params %s (%.1f s)", e["misfit"],
                                             e["params"], e["seconds"]))
    deform = float((x_true - true_model.lattice.reference_positions()[..., 1:, :]).norm(dim=-1).max())
    rec = {
        "params": {k: v for k, v in p.items()}, "sigma": sigma, "max_displacement": deform,
        "grad_rms_truth": float(rms.max()), "start": start, "truth": truth, "fitted": result.params,
        "stderr": result.stderr,
        "rel_error": {k: (result.params[k] - truth[k]) / truth[k] for k in truth},
        "error_in_stderr": {k: (result.params[k] - truth[k]) / result.stderr[k] for k in truth},
        "residual_rms": result.residual_rms, "misfit": result.misfit, "success": result.success,
        "message": result.message, "iterations": result.iterations, "evaluations": result.evaluations,
        "correlation": _correlation(result.covariance),
        "rejected_steps": sum(1 for h in result.history if h.get("rejected")),
        "history": result.history, "wall_time": time.perf_counter() - t0,
    }
    if outdir is not None:
        import json
        from pathlib import Path

        from .io import atomic_write

        outdir = Path(outdir)
        outdir.mkdir(parents=True, exist_ok=True)
        text = json.dumps(rec, indent=2, default=float)
        with atomic_write(outdir / "recover_material.json", "w") as f:  # a killed job leaves the old file or none
            f.write(text)
        recovery_figure(rec, target, true_model.positions(result.q)[..., 1:, :].detach(), x_true,
                        outdir / "recover_material.png")
    return rec


def _correlation(cov: np.ndarray) -> list:
    """Correlation matrix of a covariance; NaN rows for undetermined (infinite-variance) parameters."""
    d = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        c = cov / np.outer(d, d)
    c[~np.isfinite(c)] = np.nan
    return c.tolist()


def recovery_figure(rec: dict, target: torch.Tensor, fitted_x: torch.Tensor, true_x: torch.Tensor, path) -> None:
    """Three panels: fitted / truth with ±1 standard error per parameter; the
    misfit over the evaluations; the radial distance of the boundary nodes
    along the bundle (observed, truth, fitted), one line per load."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4), layout="constrained")
    ax = fig.subplots(1, 3)
    names = list(rec["truth"])
    ratio = [rec["fitted"][k] / rec["truth"][k] for k in names]
    err = [rec["stderr"][k] / rec["truth"][k] for k in names]
    ax[0].errorbar(range(len(names)), ratio, yerr=err, fmt="o", capsize=4, label="fitted ± 1 s.e.")
    ax[0].plot(range(len(names)), [rec["start"][k] / rec["truth"][k] for k in names], "x", color="0.5",
               label="start")
    ax[0].axhline(1.0, color="k", lw=0.8)
    ax[0].set_xticks(range(len(names)), names)
    ax[0].set_ylabel("value / truth")
    ax[0].set_title(f"recovered parameters (noise {rec['sigma']:g})")
    ax[0].legend()
    ax[1].semilogy([i for i, h in enumerate(rec["history"]) if not h.get("rejected")],
                   [h["misfit"] for h in rec["history"] if not h.get("rejected")], ".-")
    ax[1].set_xlabel("evaluation (equilibria re-solved)")
    ax[1].set_ylabel("misfit ½|r|²")
    ax[1].set_title(f"L-BFGS-B: {rec['iterations']} iterations, {rec['evaluations']} evaluations")
    rho = lambda x: x[..., 1:].norm(dim=-1)  # noqa: E731  distance from the axis (0, 0)
    k = np.arange(1, true_x.shape[-2] + 1)
    fb = true_x.shape[1] - int(rec["params"]["m"])  # the first filament of the outer ring (the sheath)
    for s in range(true_x.shape[0]):
        line, = ax[2].plot(k, rho(true_x[s, fb]).numpy(), "-", lw=1, label=f"truth, load {s + 1}")
        ax[2].plot(k, rho(target[s, fb]).numpy(), "o", ms=3, color=line.get_color())
        ax[2].plot(k, rho(fitted_x[s, fb]).numpy(), "--", color=line.get_color())
    ax[2].set_xlabel("node k")
    ax[2].set_ylabel("distance from the axis, one sheath filament")
    ax[2].set_title("observed (dots), truth (solid), fitted (dashed)")
    ax[2].legend(fontsize=7)
    from .analysis.plots import save_figure

    save_figure(fig, path, dpi=120)


def recover_material_job(cfg, outdir) -> dict:
    """The CLI job (``experiment=fit/recover_material``): ``cfg.params`` are
    :data:`RECOVERY_DEFAULTS` overrides; writes the JSON and figure into
    ``outdir`` and returns the summary record (without the history)."""
    from omegaconf import OmegaConf

    given = cfg.get("params") or {}
    given = OmegaConf.to_container(given, resolve=True) if not isinstance(given, dict) else dict(given)
    rec = recover_material(outdir, **given)
    return {k: v for k, v in rec.items() if k not in ("history", "params")}


__all__ = ["fit", "FitResult", "Observation", "angles_from_positions", "recover_material", "recovery_builder", "RECOVERY_DEFAULTS"]
