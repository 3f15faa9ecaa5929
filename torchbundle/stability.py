"""Stability of a state: lowest Hessian eigenvalues and critical loads.

A state ``q`` (2, F, n) is a stable equilibrium when the gradient vanishes and
the Hessian ``H = ∂²E/∂q²`` is positive definite. The lowest eigenpairs of
``H`` are computed from Hessian-vector products by double backward (autograd
only, docs/model.md's energy is never differentiated by hand); for a large model
the dense Hessian is never formed: SciPy's ``eigsh`` (ARPACK Lanczos,
``which="SA"``) works on a :class:`scipy.sparse.linalg.LinearOperator`.
(LOBPCG without a preconditioner did not reach even 1e-1 accuracy in 500
iterations on a pinned filament, whose penalty ``C3`` makes H badly
conditioned; with the per-filament blocks as preconditioner it is the
default above ``max_dense``.)

The eigenvectors, shaped like ``q``, are the buckling modes. A critical load
is where the lowest eigenvalue crosses zero (:func:`critical_load`).

A check that needs no solver: at ``q = 0`` the axial load
``E = N_x Σ_f x[f,n]·ê_x = N_x r Σ_{f,k} cos θ cos φ`` adds exactly ``-N_x r``
to every diagonal entry of ``H`` and nothing else, so the lowest eigenvalue is
``λ_min(H_0) - N_x r`` and ``N_cr = λ_min(H_0) / r``, with ``H_0`` the Hessian
without the load.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from ._checks import check_number, check_real
from .model import Model, detached
from .solvers.operators import BlockPreconditioner, HessianOperator, lowest_eigenpairs

EIG_METHODS = ("auto", "dense", "eigsh", "lobpcg")


@dataclass
class Eigen:
    """Lowest eigenpairs of the Hessian of one scene, or of each scene.

    values: (k,) ascending, or (S, k) for a batch.
    vectors: (k, 2, F, n) unit-norm modes (over all angles), or (S, k, 2, F, n).
    method: the method that computed them.
    products: Hessian-vector products used (for ``dense``, the columns formed).
    """

    values: torch.Tensor
    vectors: torch.Tensor
    method: str
    products: int

    def __iter__(self):  # values, vectors = lowest_eigenvalues(...)
        return iter((self.values, self.vectors))


def hessian_vector_product(model: Model, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``H(q) v`` by double backward; q and v of shape (2, F, n)."""
    return HessianOperator(model, _check(model, q, batch_ok=False)).matvec(v)


def _check(model, q, batch_ok=True):
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    if q is None:
        q = model.reference_state()
    if isinstance(q, np.ndarray):
        q = torch.as_tensor(q, dtype=model.dtype, device=model.device)
    model.check_state(q)
    if q.ndim > (4 if batch_ok else 3):
        raise ValueError(f"q must be (2, F, n){' or (S, 2, F, n)' if batch_ok else ''}, got {tuple(q.shape)}")
    return q


def lowest_eigenvalues(model: Model, q: torch.Tensor | None = None, k: int = 1, *, method: str = "auto",
                       tol: float = 1e-10, max_dense: int = 128, max_iter: int | None = None,
                       seed: int = 0) -> Eigen:
    """The ``k`` lowest eigenvalues of the Hessian of ``model.energy`` at ``q``, and their modes.

    Args:
        model: the :class:`~torchbundle.Model`.
        q: (2, F, n), or (S, 2, F, n) for a batch (each scene separately, with
            its own coefficients when the model is batched); default the
            reference state ``q = 0``.
        k: how many eigenpairs (``1 <= k < N``, ``N = 2 F n``).
        method: ``"dense"`` (form H from N products and ``torch.linalg.eigh``:
            exact, small models only), ``"eigsh"`` (ARPACK Lanczos on a
            LinearOperator, ``which="SA"``), ``"lobpcg"`` (LOBPCG preconditioned
            by the per-filament Hessian blocks, :mod:`torchbundle.solvers.operators`)
            or ``"auto"`` (dense if ``N <= max_dense``, else lobpcg, the
            fastest of the three from N ~ 300 up: docs/solvers.md,
            "Eigenvalues"). The Hessian is formed densely only by ``"dense"``.
        tol: relative tolerance of the iterative methods.
        max_dense: the largest N that ``"auto"`` solves densely.
        max_iter: iteration limit of the iterative methods (SciPy's default if None).
        seed: start vector of eigsh (reproducible). A single-vector Lanczos
            finds a degenerate eigenvalue once (e.g. the θ and φ buckling modes
            of a straight filament): ask for ``k`` larger than you need, or use
            ``"dense"``, when multiplicities matter.

    Returns:
        :class:`Eigen` with ``values`` (k,) ascending and ``vectors``
        (k, 2, F, n) of unit norm (sign fixed so the largest component is
        positive), or (S, k) and (S, k, 2, F, n) for a batch.
    """
    q = _check(model, q)
    if method not in EIG_METHODS:
        raise ValueError(f"method must be one of {EIG_METHODS}, got {method!r}")
    N = int(np.prod(model.state_shape))
    k = check_number("k", k, lambda v: 1 <= v < N, f"an integer with 1 <= k < N = {N} (the number of angles)",
                     integer=True)
    tol = check_number("tol", tol, lambda v: v >= 0, "a non-negative number")
    if q.ndim == 4:
        S = model.batch_size()
        if S is not None and S != q.shape[0]:
            raise ValueError(f"q has {q.shape[0]} scenes but the model's coefficients have {S}")
        outs = [lowest_eigenvalues(model.select(s) if S is not None else model, q[s], k, method=method, tol=tol,
                                   max_dense=max_dense, max_iter=max_iter, seed=seed) for s in range(q.shape[0])]
        return Eigen(torch.stack([o.values for o in outs]), torch.stack([o.vectors for o in outs]),
                     outs[0].method, sum(o.products for o in outs))
    if model.batch_size() is not None:
        raise ValueError("the model has batched coefficients: pass q of shape (S, 2, F, n), or use model.select(s)")
    op = HessianOperator(model, q)
    if method == "auto":
        method = "dense" if N <= max_dense else "lobpcg"
    if method == "dense":
        w, v = torch.linalg.eigh(op.dense())
        w, v = w[:k], v[:, :k].T
    elif method == "lobpcg":
        w, v = _lobpcg(model, q, op, k, tol, max_iter, seed)
    else:
        w, v = _iterative(op, k, method, tol, max_iter, seed)
    v = v / torch.linalg.vector_norm(v, dim=1, keepdim=True)
    big = v.abs().argmax(dim=1)
    v = v * torch.sign(v[torch.arange(k), big])[:, None]
    return Eigen(w.to(model.dtype), v.reshape((k,) + model.state_shape).to(model.dtype), method, op.products)


def _lobpcg(model, q, op: HessianOperator, k: int, tol: float, max_iter, seed: int):
    """LOBPCG preconditioned by the per-filament blocks (:mod:`torchbundle.solvers.operators`),
    to a residual ``tol`` times the Hessian's scale; a residual above it raises."""
    prec = BlockPreconditioner(model)
    prec.update(q)
    max_iter = 500 if max_iter is None else max_iter
    w, V, res, its = lowest_eigenpairs(op, prec, k, tol=tol, max_iter=max_iter, seed=seed)
    if float(res.max()) > 10 * tol * prec.scale:
        raise RuntimeError(f"lobpcg did not converge to tol={tol} in max_iter={max_iter} (residual "
                           f"{float(res.max()):.2e} against {tol * prec.scale:.2e}); raise max_iter or tol")
    return torch.as_tensor(w), torch.as_tensor(V.T.copy())


def _iterative(op: HessianOperator, k: int, method: str, tol: float, max_iter, seed: int):
    import scipy.sparse.linalg as sla

    A = op.linear_operator()
    rng = np.random.default_rng(seed)
    ncv = min(op.size - 1, max(2 * k + 1, 40))
    try:
        w, v = sla.eigsh(A, k=k, which="SA", tol=tol, v0=rng.standard_normal(op.size), ncv=ncv, maxiter=max_iter)
    except sla.ArpackNoConvergence as exc:
        raise RuntimeError(f"eigsh did not converge to tol={tol} in max_iter={max_iter} "
                           f"({len(exc.eigenvalues)} of {k} eigenvalues); raise max_iter or tol") from None
    order = np.argsort(w)
    return torch.as_tensor(w[order]), torch.as_tensor(v[:, order].T.copy())


def lowest_eigenvalue(model: Model, q: torch.Tensor | None = None, **kwargs) -> float:
    """The smallest Hessian eigenvalue at ``q`` (one scene), a float."""
    return float(lowest_eigenvalues(model, q, 1, **kwargs).values[0])


def critical_load(build: Callable[[float], Model], lo: float, hi: float, q: torch.Tensor | None = None,
                  rtol: float = 1e-4, *, max_evals: int = 100, grad: bool = False, **eig_kwargs):
    """The load at which the smallest Hessian eigenvalue of state ``q`` crosses zero.

    ``f(P) = λ_min(H(build(P), q))`` is computed at the ends of the bracket
    ``[lo, hi]``, which must have opposite signs, and its root is found by
    Brent's method (bisection safeguarded secant / inverse quadratic steps)
    to a relative tolerance ``rtol`` in the load.

    Args:
        build: ``build(load) -> Model``.
        lo, hi: the bracket, ``lo < hi``.
        q: (2, F, n) state whose stability is tested; default the reference
            state ``q = 0`` (straight filaments, an equilibrium under any
            axial load). The state is held fixed: for the straight state this
            is the classical bifurcation (Euler) load. ``q = 0`` is an
            equilibrium only when no term pushes there: the non-overlap
            penalty ``C1 exp(-C2 u)`` has a non-zero slope at ``u = 1`` and
            swells a bundle (an axisymmetric 5×15 bundle has ``λ_min < 0`` at
            ``q = 0`` with no load at all); pass a solved state instead.
        rtol: relative tolerance in the load.
        max_evals: limit on Hessian eigen-solves.
        grad: return the load as a 0-dim tensor attached to the autograd
            graph of the model's coefficients given as tensors with
            ``requires_grad=True`` (those ``build`` closes over). At the root
            ``λ(θ, P_cr) = 0``, so ``dP_cr/dθ = -(∂λ/∂θ)/(∂λ/∂P)``, and with the
            unit eigenvector ``v`` at the critical point ``∂λ/∂· = vᵀ(∂H/∂·)v``
            (Hellmann-Feynman), computed by autograd from ``vᵀHv`` (double
            backward). For this ``build`` is called once more with the load as a
            0-dim float64 tensor that requires grad, and must pass it on as a
            tensor (``tb.AxialLoad(load)``, not ``float(load)``). The state
            ``q`` is held fixed, as in the value. At a multiple eigenvalue
            (a single filament's θ and φ modes) the derivative is that of the
            mode found; by the symmetry that makes them equal, it is the same.
        **eig_kwargs: passed to :func:`lowest_eigenvalues` (``method``, ``tol``...).

    Returns:
        The critical load, a float (``grad=False``) or a 0-dim float64 tensor.

    Raises:
        ValueError: a bad bracket, or one whose ends give eigenvalues of the
        same sign (the message gives both).
    """
    lo, hi = (check_real(name, v, "a finite number") for name, v in (("lo", lo), ("hi", hi)))
    if not lo < hi:
        raise ValueError(f"the bracket must have lo < hi, got lo={lo}, hi={hi}")
    rtol = check_number("rtol", rtol, lambda v: v > 0, "a positive number")
    if not callable(build):
        raise TypeError(f"build must be a callable load -> Model, got {type(build).__name__}")
    count = [0]

    def f(load):
        count[0] += 1
        model = build(float(load))
        if not isinstance(model, Model):
            raise TypeError(f"build(load) must return a torchbundle Model, got {type(model).__name__}")
        qq = model.reference_state() if q is None else q
        return lowest_eigenvalue(model, qq, **eig_kwargs)

    f_lo, f_hi = f(lo), f(hi)
    if f_lo == 0:
        return float(lo)
    if f_hi == 0:
        return float(hi)
    if (f_lo > 0) == (f_hi > 0):
        raise ValueError(f"the bracket [lo={lo}, hi={hi}] contains no sign change of the lowest eigenvalue "
                         f"(λ_min = {f_lo:.6g} at lo and {f_hi:.6g} at hi): "
                         + ("raise hi" if f_lo > 0 else "lower lo") + " so that the state is stable at one end "
                         "and unstable at the other")
    from scipy.optimize import brentq

    scale = max(abs(lo), abs(hi))
    p_cr = float(brentq(f, lo, hi, xtol=rtol * scale * 1e-2, rtol=max(rtol, 4 * np.finfo(float).eps),
                        maxiter=max_evals))
    if not grad:
        return p_cr
    return _attach_critical_load(build, p_cr, q, eig_kwargs)


def _attach_critical_load(build, p_cr: float, q, eig_kwargs) -> torch.Tensor:
    """``P_cr`` as a tensor with ``dP_cr/dθ = -(vᵀ H_θ v)/(vᵀ H_P v)`` (see :func:`critical_load`)."""
    load = torch.tensor(p_cr, dtype=torch.float64, requires_grad=True)
    model = build(load)
    if not isinstance(model, Model):
        raise TypeError(f"build(load) must return a torchbundle Model, got {type(model).__name__}")
    qq = (model.reference_state() if q is None else q).detach()
    v = lowest_eigenvalues(detached(model), qq, 1, **eig_kwargs).vectors[0]
    with torch.enable_grad():
        x = qq.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(model._energy_eager(x).sum(), x, create_graph=True)
        (hv,) = torch.autograd.grad((g * v).sum(), x, create_graph=True)
        lam = (hv * v).sum()  # vᵀ H v = λ at the critical point, a function of P and θ
        (dlam_dp,) = torch.autograd.grad(lam, load, retain_graph=True, allow_unused=True)
    if dlam_dp is None or float(dlam_dp) == 0.0:
        raise ValueError("critical_load(grad=True): the lowest eigenvalue does not depend on the load as build "
                         "passes it on; build must hand the load tensor to a term as a tensor "
                         "(tb.AxialLoad(load)), not as float(load)")
    dlam_dp = dlam_dp.detach()
    # value p_cr; gradient -(∂λ/∂θ)/(∂λ/∂P) for every θ the model's buffers were built from
    out = torch.tensor(p_cr, dtype=torch.float64) - (lam - lam.detach()) / dlam_dp
    return out


__all__ = ["Eigen", "HessianOperator", "hessian_vector_product", "lowest_eigenvalues", "lowest_eigenvalue",
           "critical_load"]
