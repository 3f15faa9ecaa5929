"""The certificate on a result: the lowest Hessian eigenvalue, whether the
state is a local minimum, and the push off a saddle.

``stable`` means the gradient is below gtol *and* the lowest eigenvalue of
the Hessian is above ``-tol``, with ``tol = 1e-8`` times the largest
diagonal entry of the Hessian (rounding of the assembled matrix, and the
near-zero modes of a symmetric scene, sit far inside it).

How the eigenvalue is found:

* from the exact sparse Hessian (:mod:`.hessian`), when the model allows
  its assembly in at most ``max_products`` products: the pivots of a
  symmetric factorisation count the negative eigenvalues (Sylvester's law
  of inertia); the lowest eigenvalue is then found by shift-invert Lanczos
  around 0 (no negative ones) or by Lanczos on the matrix (some);
* otherwise (``matrix_free``: by default when assembling would cost more
  than ``ASSEMBLY_WORK`` products x unknowns) without any matrix: LOBPCG on
  Hessian-vector products, preconditioned by the per-filament blocks
  (:mod:`.operators`), to a residual ``|H v - lam v| <= 1e-6 x`` the
  Hessian's scale. ``lam`` is a Rayleigh quotient, an upper bound of the
  lowest eigenvalue, so ``lam < -tol`` proves a saddle; and a block with an
  eigenvalue below ``-tol`` proves one too (Cauchy's interlacing: the lowest
  eigenvalue of ``H`` is at most that of any diagonal block), before any
  iteration. ``stable`` is ``lam > -tol`` at that residual.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .hessian import Factor, HessianAssembler
from .operators import BlockPreconditioner, HessianOperator, lowest_eigenpair


# Above this many products x unknowns an assembled Hessian (and its
# factorisation) costs more than the matrix-free certificate (measured in
# docs/solvers.md, "Scale": the assembled one wins up to ~4e5, as on the
# thesis's 5 x 5 and 5 x 15 bundles at n = 12; the matrix-free one from ~1.5e6).
ASSEMBLY_WORK = 500_000
EIG_RTOL = 1e-8      # stable: lowest eigenvalue > -EIG_RTOL x the Hessian's scale
LOBPCG_RTOL = 1e-6   # the matrix-free certificate's residual, relative to the Hessian's scale


@dataclass
class Certificate:
    """``min_eigenvalue`` (float), its eigenvector ``vector`` (2, F, n), ``stable`` (bool: above ``-tol``;
    None when the matrix-free certificate could not decide: its eigenvalue above ``-tol`` but not converged),
    ``tol``, ``negatives`` (the count of negative eigenvalues where known), ``how`` and, for the
    matrix-free certificate, ``residual`` (``|H v - lam v|`` of the unit eigenvector)."""

    min_eigenvalue: float
    vector: torch.Tensor
    stable: bool | None
    tol: float
    negatives: int | None
    how: str
    residual: float | None = None


def certify(model, q: torch.Tensor, *, assembler: HessianAssembler | None = None, H=None,
            max_products: int = 20000, v0: torch.Tensor | None = None, matrix_free: bool | None = None,
            preconditioner=None, deadline: float | None = None) -> Certificate:
    """The lowest Hessian eigenvalue of one scene at ``q`` (2, F, n) and whether it is a minimum.

    ``matrix_free``: ``None`` chooses (assembled while it costs at most
    ``ASSEMBLY_WORK`` products x unknowns); ``preconditioner`` a
    :class:`~.operators.BlockPreconditioner` to reuse; ``deadline`` a
    ``time.perf_counter()`` value after which :class:`TimeoutError` is raised."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    shape = tuple(q.shape)
    N = int(np.prod(shape))
    if H is None and matrix_free is None:
        from .hessian import products_per_assembly

        matrix_free = assembler is None and products_per_assembly(model) * N > ASSEMBLY_WORK
    if H is None and matrix_free:
        return certify_matrix_free(model, q, preconditioner=preconditioner, v0=v0, deadline=deadline)
    if H is None:
        asm = assembler if assembler is not None else HessianAssembler(model)
        if asm.num_products <= max_products:
            asm.deadline = deadline
            try:
                H = asm.assemble(q)
            finally:
                asm.deadline = None
    start = None if v0 is None else v0.detach().reshape(-1).cpu().to(torch.float64).numpy()
    if start is not None and not np.any(start):
        start = None
    if H is not None:
        diag = np.abs(H.diagonal())
        tol = EIG_RTOL * float(diag.max() if diag.size else 1.0)
        if N <= 3:
            w, V = np.linalg.eigh(H.toarray())
            lam, vec, neg, how = float(w[0]), V[:, 0], int((w < 0).sum()), "dense"
        else:
            fac = Factor(H)
            neg = 0 if fac.pd else None
            if fac.pd:
                op = LinearOperator((N, N), matvec=fac.solve, dtype=np.float64)
                w, V = eigsh(H, k=1, sigma=0.0, which="LM", OPinv=op, v0=start, tol=1e-10)
                how = f"positive definite ({fac.kind}) + shift-invert Lanczos"
            else:
                w, V = eigsh(H, k=1, which="SA", v0=start, tol=1e-8, maxiter=max(1000, 20 * N))
                how = "Lanczos (sparse Hessian)"
            lam, vec = float(w[0]), V[:, 0]
    else:
        op = HessianOperator(model, q).linear_operator()
        w, V = eigsh(op, k=1, which="SA", v0=start, tol=1e-6, maxiter=max(300, N))
        lam, vec, neg = float(w[0]), V[:, 0], None
        d = float(np.abs(op.matvec(np.eye(1, N, 0).ravel())).max())
        tol = EIG_RTOL * max(d, abs(lam), 1.0)
        how = "Lanczos (Hessian-vector products)"
    vec_t = torch.as_tensor(vec.reshape(shape), dtype=q.dtype, device=q.device)
    return Certificate(min_eigenvalue=lam, vector=vec_t, stable=bool(lam > -tol),
                       tol=tol, negatives=neg, how=how)


def certify_matrix_free(model, q: torch.Tensor, *, preconditioner=None, v0: torch.Tensor | None = None,
                        deadline: float | None = None, rtol: float = LOBPCG_RTOL) -> Certificate:
    """The certificate without a matrix: block-preconditioned LOBPCG on Hessian-vector products."""
    op = HessianOperator(model, q)
    prec = preconditioner if preconditioner is not None else BlockPreconditioner(model)
    before = prec.products
    prec.update(q, deadline)  # at this state: the blocks also bound the lowest eigenvalue from above
    scale = prec.scale
    tol = EIG_RTOL * scale
    start = v0
    if prec.lowest < -tol:  # a negative block: a saddle, and its mode is a good start
        start = prec.lowest_mode()
    lam, vec, res, its = lowest_eigenpair(op, prec, tol=rtol, v0=start, deadline=deadline)
    if lam > -tol and res > 10 * rtol * scale:  # not converged: once more, longer, from where it stopped
        lam, vec, res, its2 = lowest_eigenpair(op, prec, tol=rtol, v0=torch.as_tensor(vec), max_iter=1500,
                                               deadline=deadline)
        its += its2
    lam = min(lam, prec.lowest) if prec.lowest < -tol else lam
    converged = res <= 10 * rtol * scale
    how = (f"LOBPCG on Hessian-vector products, block-preconditioned ({its} iterations, residual "
           f"{res:.1e}{'' if converged else f' above its target {rtol * scale:.1e}'}, "
           f"{op.products + prec.products - before} products)")
    vec_t = torch.as_tensor(np.asarray(vec).reshape(tuple(q.shape)), dtype=q.dtype, device=q.device)
    # a Rayleigh quotient below -tol proves a saddle even unconverged; above it, only a converged one proves a minimum
    stable = False if lam <= -tol else (True if converged else None)
    return Certificate(min_eigenvalue=float(lam), vector=vec_t, stable=stable, tol=tol, negatives=None,
                       how=how, residual=res)


def escape(model, q: torch.Tensor, cert: Certificate, max_angle: float = 0.3):
    """A state off the saddle ``q`` along the eigenvector of its negative
    eigenvalue: of ``q ± a v`` with the largest angle change ``a`` in
    ``max_angle, max_angle/3, ...``, the one of lowest finite energy below
    ``E(q)``. None when no such state is found."""
    v = cert.vector / cert.vector.abs().max().clamp_min(torch.finfo(q.dtype).tiny)
    e0 = float(model.energy(q).detach())
    best, best_e = None, e0
    a = max_angle
    for _ in range(8):
        for sign in (1.0, -1.0):
            trial = q + sign * a * v
            e = float(model.energy(trial).detach())
            if math.isfinite(e) and e < best_e:
                best, best_e = trial, e
        if best is not None:
            return best
        a /= 3.0
    return best
