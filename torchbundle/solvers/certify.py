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
* otherwise by Lanczos on Hessian-vector products (double backward),
  warm-started from the previous eigenvector when there is one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .hessian import Factor, HessianAssembler


@dataclass
class Certificate:
    """``min_eigenvalue`` (float), its eigenvector ``vector`` (2, F, n), ``stable`` (bool: above ``-tol``),
    ``tol``, ``negatives`` (the count of negative eigenvalues where known) and ``how``."""

    min_eigenvalue: float
    vector: torch.Tensor
    stable: bool
    tol: float
    negatives: int | None
    how: str


def certify(model, q: torch.Tensor, *, assembler: HessianAssembler | None = None, H=None,
            max_products: int = 20000, v0: torch.Tensor | None = None) -> Certificate:
    """The lowest Hessian eigenvalue of one scene at ``q`` (2, F, n) and whether it is a minimum."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    shape = tuple(q.shape)
    N = int(np.prod(shape))
    if H is None:
        asm = assembler if assembler is not None else HessianAssembler(model)
        if asm.num_products <= max_products:
            H = asm.assemble(q)
    start = None if v0 is None else v0.detach().reshape(-1).cpu().to(torch.float64).numpy()
    if start is not None and not np.any(start):
        start = None
    if H is not None:
        diag = np.abs(H.diagonal())
        tol = 1e-8 * float(diag.max() if diag.size else 1.0)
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
        asm = _HVP(model, q)
        op = LinearOperator((N, N), matvec=asm, dtype=np.float64)
        w, V = eigsh(op, k=1, which="SA", v0=start, tol=1e-6, maxiter=max(300, N))
        lam, vec, neg = float(w[0]), V[:, 0], None
        d = float(np.abs(asm(np.eye(1, N, 0).ravel())).max())
        tol = 1e-8 * max(d, abs(lam), 1.0)
        how = "Lanczos (Hessian-vector products)"
    vec_t = torch.as_tensor(vec.reshape(shape), dtype=q.dtype, device=q.device)
    return Certificate(min_eigenvalue=lam, vector=vec_t, stable=bool(lam > -tol),
                       tol=tol, negatives=neg, how=how)


class _HVP:
    """``v -> H v`` (float64 arrays) by double backward at a fixed state."""

    def __init__(self, model, q):
        self.shape = tuple(q.shape)
        with torch.enable_grad():
            self.q = q.detach().clone().requires_grad_(True)
            (self.g,) = torch.autograd.grad(model._energy_eager(self.q), self.q, create_graph=True)

    def __call__(self, v):
        v = torch.as_tensor(np.asarray(v, dtype=np.float64).reshape(self.shape), dtype=self.q.dtype)
        if not self.g.requires_grad:
            return np.zeros(v.numel())
        with torch.enable_grad():
            (hv,) = torch.autograd.grad(self.g, self.q, grad_outputs=v, retain_graph=True)
        return hv.detach().reshape(-1).cpu().to(torch.float64).numpy()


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
