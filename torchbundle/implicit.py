"""Differentiable equilibria: gradients of a minimum with respect to the coefficients.

At a minimum ``q*(θ)`` of ``E(q, θ)`` the gradient vanishes, ``g(q*, θ) = 0``.
The implicit function theorem gives ``dq*/dθ = -H⁻¹ ∂g/∂θ`` with the Hessian
``H = ∂²E/∂q²`` at ``q*``, so for any function ``f(q*)``::

    df/dθ = -(∂²E/∂θ∂q)ᵀ λ,   H λ = ∂f/∂q.

:func:`attach` returns ``q*`` joined to the autograd graph of every buffer of
the model that requires grad: the coefficients given as tensors with
``requires_grad=True`` (``tb.Springs(k=torch.tensor(0.07, requires_grad=True))``,
see :meth:`EnergyTerm.coefficient <torchbundle.EnergyTerm.coefficient>`).
Any function of the returned state (positions, measures, the energy) can
call ``.backward()``; the backward pass is one linear solve with ``H`` and
one vector-Jacobian product, ``∂(g·λ)/∂θ``, both by autograd (double
backward through the eager energy, also for a compiled model: compiled
graphs have no double backward).

The linear algebra (``method``):

* ``"dense"``: ``H`` formed from ``N`` Hessian-vector products (``N = 2Fn``,
  all scenes of a batch at once), Cholesky-factored once. A failed
  factorisation is an indefinite Hessian (a saddle); the lowest eigenvalue is
  estimated by inverse iteration on the factor and must exceed
  ``eig_rtol * max|H_ii|``, or the state is refused as singular;
* ``"cg"``: conjugate gradients on Hessian-vector products, preconditioned by
  the exact diagonal blocks of ``H`` of each filament (block Jacobi). The
  blocks come from ``2n × (colours)`` products: filaments are coloured so
  that no two joined by a spring or a non-overlap cell share a colour, and
  every filament of one colour is probed at once. A direction of
  non-positive curvature stops the solve with an error. With ``certify``
  the lowest eigenvalue of each scene is computed first by Lanczos
  (:func:`torchbundle.stability.lowest_eigenvalues`, ``"eigsh"``);
* ``"auto"``: dense when ``N <= max_dense`` (2000), else cg.

The Hessian is block-diagonal over the scenes of a batch (scenes never mix),
so a batch ``q`` of shape (S, 2, F, n) with per-scene coefficients (S,) is
one solve with S blocks.

A coefficient computed from a parameter (``tb.AxialLoad(loads * p)``) is a
node of the caller's graph: as anywhere in PyTorch, a second backward pass
through it needs ``retain_graph=True`` in the first (or a rebuilt model).

Limits: the lattice's length and radius are numbers, not differentiable
(a tensor that requires grad is refused by the lattice with a message that
says so); only the model's buffers carry gradients. ``q*`` must be an
equilibrium (its gradient RMS at most ``max_grad_rms``) and a strict
minimum; a minimum on a symmetry orbit (a free rotation) is singular and
refused.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch.autograd.function import once_differentiable

from ._checks import check_number
from .model import Model, detached, grad_buffers  # with Model: the solvers and tb.stability use them too
from .solvers.dispatch import use_attach
from .stability import lowest_eigenvalues

METHODS = ("auto", "dense", "cg")


class NotAMinimumError(ValueError):
    """The state is not a certified strict minimum: its Hessian is indefinite
    or singular there (a saddle, a maximum, a flat direction), so the
    implicit function theorem gives no derivative. ``min_eigenvalue`` holds
    the lowest eigenvalue (or its estimate) of each scene where known."""

    def __init__(self, message: str, min_eigenvalue=None, mode=None):
        super().__init__(message)
        self.min_eigenvalue = min_eigenvalue
        self.mode = mode  # the lowest eigenvector, shaped like q, where the dense path computed it


# -- Hessian solves -------------------------------------------------------------
class HessianSolver:
    """``H⁻¹`` at an equilibrium ``q`` of ``model`` (one scene (2, F, n) or a
    batch (S, 2, F, n)), certified a strict minimum on construction.

    Args:
        model: the :class:`~torchbundle.Model` (its coefficients' autograd
            graph is not used: the Hessian is of a :func:`detached` copy).
        q: the equilibrium.
        method: ``"auto"``, ``"dense"`` or ``"cg"`` (module docstring).
        max_dense: the largest ``N`` that ``"auto"`` solves densely.
        eig_rtol: a scene whose lowest eigenvalue is ``<= eig_rtol * max_i |H_ii|``
            is refused as singular.
        cg_rtol: CG stops at a residual ``<= cg_rtol * |rhs|`` in each scene.
        cg_maxiter: CG iteration limit (default ``10 N``).
        certify: for ``"cg"``, compute the lowest eigenvalue first (Lanczos).
        nullspace: ``"refuse"`` (default) a singular Hessian, or ``"project"``
            (dense only): solve on the complement of the flat directions
            (eigenvalues ``<= eig_rtol * max|H_ii|``), for a minimum that is
            degenerate by a symmetry (a buckled single filament turns freely
            about its axis) and a differentiated quantity invariant under it
            (the end shortening, the energy); a right-hand side with a
            component above ``null_rtol`` along the flat directions is refused
            (unless its norm is below 1e-9: the energy's own ``∂E/∂q = g ≈ 0``).
        null_rtol: see ``nullspace``.

    Raises:
        NotAMinimumError: an indefinite or singular Hessian.
    """

    def __init__(self, model: Model, q: torch.Tensor, *, method: str = "auto", max_dense: int = 2000,
                 eig_rtol: float = 1e-10, cg_rtol: float = 1e-10, cg_maxiter: int | None = None,
                 certify: bool = True, nullspace: str = "refuse", null_rtol: float = 1e-6):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        max_dense = check_number("max_dense", max_dense, lambda v: v >= 1, "a positive integer", integer=True)
        eig_rtol, cg_rtol = (check_number(name, v, lambda x: x >= 0 and math.isfinite(x), "a finite number >= 0")
                             for name, v in (("eig_rtol", eig_rtol), ("cg_rtol", cg_rtol)))
        if cg_maxiter is not None:
            cg_maxiter = check_number("cg_maxiter", cg_maxiter, lambda v: v >= 1, "a positive integer or None",
                                      integer=True)
        if nullspace not in ("refuse", "project"):
            raise ValueError(f"nullspace must be 'refuse' or 'project', got {nullspace!r}")
        self.nullspace, self.null_rtol = nullspace, float(null_rtol)
        # a right-hand side this small is noise (e.g. the energy's, dE/dq = g ≈ 0 at q*): not checked
        self.null_atol = 1e-9
        self.model = detached(model)
        q = self.model.check_state(q).detach()
        if q.ndim not in (3, 4):
            raise ValueError(f"q must be (2, F, n) or (S, 2, F, n), got {tuple(q.shape)}")
        S = self.model.batch_size()
        if S is not None and (q.ndim != 4 or q.shape[0] != S):
            raise ValueError(f"the model's coefficients have {S} scenes: q must be ({S}, 2, F, n), "
                             f"got {tuple(q.shape)}")
        self.single = q.ndim == 3
        self.q = q[None] if self.single else q  # (S, 2, F, n)
        self.S = self.q.shape[0]
        self.N = int(math.prod(self.model.state_shape))
        self.method = ("dense" if self.N <= max_dense else "cg") if method == "auto" else method
        if nullspace == "project" and self.method != "dense":
            raise ValueError("nullspace='project' needs method='dense' (the flat directions come from eigh)")
        self.eig_rtol, self.cg_rtol = float(eig_rtol), float(cg_rtol)
        self.cg_maxiter = cg_maxiter or 10 * self.N
        self.products = 0
        self.cg_iterations = 0
        self._batched_ok = True
        self.chunk = 128  # directions per batched backward
        self.min_eigenvalue = None  # (S,) where computed
        qb = self.q if not self.single else self.q[0]
        with torch.enable_grad():
            self._qq = qb.clone().requires_grad_(True)
            (self._g,) = torch.autograd.grad(self.model._energy_eager(self._qq).sum(), self._qq, create_graph=True)
        if not self._g.requires_grad:
            raise NotAMinimumError("the energy is linear in q (its Hessian is zero): no equilibrium to differentiate")
        if self.method == "dense":
            self._dense()
        else:
            self._preconditioner()
            if certify:
                self._certify()

    # H v for v (S, 2, F, n)
    def hvp(self, v: torch.Tensor) -> torch.Tensor:
        self.products += 1
        vv = v[0] if self.single else v
        with torch.enable_grad():
            (hv,) = torch.autograd.grad(self._g, self._qq, grad_outputs=vv, retain_graph=True)
        return hv.detach()[None] if self.single else hv.detach()

    def _columns(self, V: torch.Tensor) -> torch.Tensor:
        """``H v`` for each of the K directions ``V`` (K, 2, F, n), the same in
        every scene: (K, S, 2, F, n). One batched backward (vmap over the
        directions) where autograd supports it, else K products."""
        K = V.shape[0]
        if K > self.chunk:
            return torch.cat([self._columns(V[i:i + self.chunk]) for i in range(0, K, self.chunk)])
        Vb = V[:, None].expand((K,) + tuple(self.q.shape))
        Vb = Vb[:, 0] if self.single else Vb
        if self._batched_ok:
            try:
                with torch.enable_grad():
                    (hv,) = torch.autograd.grad(self._g, self._qq, grad_outputs=Vb.contiguous(), retain_graph=True,
                                                is_grads_batched=True)
                self.products += K
                hv = hv.detach()
                return hv[:, None] if self.single else hv
            except RuntimeError:
                self._batched_ok = False
        return torch.stack([self.hvp(V[i].expand(self.q.shape)) for i in range(K)])

    def _dense(self):
        S, N = self.S, self.N
        eye = torch.eye(N, dtype=self.q.dtype, device=self.q.device)
        H = self._columns(eye.reshape((N,) + self.model.state_shape)).reshape(N, S, N).permute(1, 2, 0)
        H = 0.5 * (H + H.transpose(-1, -2))
        self._scale = H.diagonal(dim1=-2, dim2=-1).abs().amax(-1)
        tol = self.eig_rtol * self._scale
        L, info = torch.linalg.cholesky_ex(H)
        if bool((info != 0).any()) or self.nullspace == "project":
            w, V = torch.linalg.eigh(H)
            self.min_eigenvalue = w[:, 0]
            mode = V[..., 0].reshape(self.q.shape)
            self._check_indefinite(w[:, 0], tol, mode=mode[0] if self.single else mode)
            flat = w <= tol[:, None]
            if bool(flat.any()):
                self._check_singular(w[:, 0], tol)  # refuses unless nullspace="project"
            self._V, self._w, self._flat = V, w, flat
            self._L = None
            return
        self._L = L
        # lowest eigenvalue by inverse iteration on the factor (an upper bound that converges from above)
        gen = torch.Generator(device="cpu").manual_seed(0)
        x = torch.randn(S, N, 1, dtype=self.q.dtype, generator=gen).to(self.q.device)
        lam = None
        for _ in range(50):
            x = x / torch.linalg.vector_norm(x, dim=-2, keepdim=True)
            y = torch.cholesky_solve(x, L)
            new = 1.0 / (x * y).sum((-1, -2))
            done = lam is not None and bool(((new - lam).abs() <= 1e-6 * lam.abs()).all())
            lam, x = new, y
            if done:
                break
        self.min_eigenvalue = lam
        self._check_singular(lam, tol)

    def _check_indefinite(self, lam, tol, how="lowest eigenvalue", mode=None):
        bad = [s for s in range(self.S) if float(lam[s]) < -float(tol[s])]
        if bad:
            raise NotAMinimumError(
                f"q is not a minimum: the Hessian is indefinite in scene(s) {bad} ({how} "
                f"{', '.join(f'{float(lam[s]):.4g}' for s in bad)}): a saddle or a maximum, e.g. a straight "
                f"column above its critical load. Solve to a stable minimum first (tb.stability.lowest_eigenvalues "
                f"tells), or perturb the state along the negative mode and re-solve", lam, mode)

    def _check_singular(self, lam, tol):
        bad = [s for s in range(self.S) if not float(lam[s]) > float(tol[s])]
        if bad and self.nullspace != "project":
            raise NotAMinimumError(
                f"q is not a strict minimum: the Hessian is singular in scene(s) {bad} (lowest eigenvalue "
                f"{', '.join(f'{float(lam[s]):.4g}' for s in bad)}, within eig_rtol={self.eig_rtol:g} x max|H_ii| = "
                f"{', '.join(f'{float(tol[s]):.4g}' for s in bad)} of zero): at a critical load, or on a flat "
                f"direction (a buckled single filament turns freely about its axis), the equilibrium does not "
                f"move smoothly with the coefficients. For a quantity that does not change along a symmetry's "
                f"flat direction, pass nullspace='project' (dense only) to tb.implicit.attach, "
                f"tb.implicit.jacobian or tb.implicit.HessianSolver; tb.minimize(implicit=True) does not take "
                f"it: minimize without implicit=True, then tb.implicit.attach(model, res.q, "
                f"nullspace='project')", lam)

    def _colours(self) -> torch.Tensor:
        """A distance-1 colouring of the filaments (lattice neighbours differ):
        enough for the diagonal blocks the preconditioner needs."""
        from .solvers.hessian import filament_graph

        nbr = filament_graph(self.model.lattice)
        F = len(nbr)
        colour = [-1] * F
        for f in range(F):
            used = {colour[g] for g in nbr[f]}
            colour[f] = next(c for c in range(F) if c not in used)
        return torch.tensor(colour, device=self.q.device)

    def _preconditioner(self):
        S, F, n = self.S, self.model.lattice.num_filaments, self.model.lattice.n
        colour = self._colours()
        blocks = self.q.new_zeros(S, F, 2, n, 2, n)
        ncol = int(colour.max()) + 1
        V = self.q.new_zeros((ncol, 2, n) + self.model.state_shape)
        for c in range(ncol):
            sel = colour == c
            for comp in range(2):
                for k in range(n):
                    V[c, comp, k, comp, sel, k] = 1.0
        HV = self._columns(V.reshape((-1,) + self.model.state_shape)).reshape((ncol, 2, n, S) + self.model.state_shape)
        for c in range(ncol):
            sel = colour == c
            for comp in range(2):
                # column (comp, k) of the block of every filament f of colour c: H[(·, f, ·), (comp, f, k)]
                blocks[:, sel, :, :, comp, :] = HV[c, comp][:, :, :, sel, :].permute(1, 3, 2, 4, 0)
        B = blocks.reshape(S, F, 2 * n, 2 * n)
        # Exact blocks are symmetric (H is); a term coupling filaments beyond
        # springs and cells leaks other filaments' columns into them, which shows
        # as asymmetry: those get Jacobi on |diag| instead.
        asym = (B - B.transpose(-1, -2)).flatten(2).norm(dim=-1) > 1e-8 * B.flatten(2).norm(dim=-1)
        B = 0.5 * (B + B.transpose(-1, -2))
        self._scale = B.diagonal(dim1=-2, dim2=-1).abs().flatten(1).amax(-1)  # max |H_ii|
        L, info = torch.linalg.cholesky_ex(B)
        indefinite = (info != 0) & ~asym
        if bool(indefinite.any()):
            # an exact diagonal block of H that is not positive definite: H is not either
            bad = sorted({int(s) for s in torch.nonzero(indefinite)[:, 0]})
            w = torch.stack([torch.linalg.eigvalsh(B[s])[indefinite[s]].min() for s in bad])
            self._check_indefinite_blocks(bad, w)
        fallback = (info != 0) | asym
        if bool(fallback.any()):
            d = B.diagonal(dim1=-2, dim2=-1).abs().clamp_min(torch.finfo(B.dtype).tiny)
            L = torch.where(fallback[..., None, None], torch.diag_embed(d.sqrt()), L)
        self._PL = L  # (S, F, 2n, 2n)
        self._n, self._F = n, F

    def _check_indefinite_blocks(self, bad, w):
        raise NotAMinimumError(
            f"q is not a minimum: the Hessian is indefinite in scene(s) {bad} (a filament's diagonal block of H "
            f"has eigenvalue {', '.join(f'{float(x):.4g}' for x in w)}): a saddle or a maximum. Solve to a stable "
            f"minimum first", w)

    def _precondition(self, r: torch.Tensor) -> torch.Tensor:
        S, F, n = self.S, self._F, self._n
        rb = r.permute(0, 2, 1, 3).reshape(S, F, 2 * n, 1)
        z = torch.cholesky_solve(rb, self._PL)
        return z.reshape(S, F, 2, n).permute(0, 2, 1, 3).contiguous()

    def _certify(self):
        lams = []
        for s in range(self.S):
            m = self.model.select(s) if self.model.batch_size() is not None else self.model
            lams.append(lowest_eigenvalues(m, self.q[s], 1, method="eigsh", tol=1e-8).values[0])
        lam = torch.stack(lams).to(self.q.dtype)
        self.min_eigenvalue = lam
        tol = self.eig_rtol * self._scale
        self._check_indefinite(lam, tol, "lowest eigenvalue (Lanczos)")
        self._check_singular(lam, tol)

    def solve(self, rhs: torch.Tensor, check_null: bool = True) -> torch.Tensor:
        """``H⁻¹ rhs`` for rhs shaped like ``q`` (with ``nullspace="project"``,
        on the complement of the flat directions; ``check_null`` refuses a
        right-hand side with a component along them above ``null_rtol``)."""
        b = rhs.detach().to(self.q.dtype)
        b = b[None] if self.single else b
        if self.method == "dense" and self._L is not None:
            x = torch.cholesky_solve(b.reshape(self.S, self.N, 1), self._L).reshape(self.q.shape)
        elif self.method == "dense":
            c = (self._V.transpose(-1, -2) @ b.reshape(self.S, self.N, 1))[..., 0]  # (S, N)
            if check_null and bool(self._flat.any()):
                along = torch.where(self._flat, c, torch.zeros_like(c)).norm(dim=-1)
                bn = b.reshape(self.S, -1).norm(dim=-1)
                bad = [s for s in range(self.S)
                       if float(along[s]) > self.null_rtol * float(bn[s]) and float(bn[s]) > self.null_atol]
                if bad:
                    raise NotAMinimumError(
                        f"the differentiated quantity changes along the Hessian's flat direction in scene(s) {bad} "
                        f"(component {', '.join(f'{float(along[s] / bn[s]):.3g}' for s in bad)} of its gradient, "
                        f"> null_rtol={self.null_rtol:g}): it is not invariant under the symmetry, so its "
                        f"derivative at this degenerate minimum does not exist")
            y = torch.where(self._flat, torch.zeros_like(c), c / torch.where(self._flat, torch.ones_like(self._w),
                                                                                self._w))
            x = (self._V @ y[..., None])[..., 0].reshape(self.q.shape)
        else:
            x = self._cg(b)
        return x[0] if self.single else x

    def _cg(self, b: torch.Tensor) -> torch.Tensor:
        dims = (1, 2, 3)
        x = torch.zeros_like(b)
        r = b.clone()
        bnorm = torch.linalg.vector_norm(b, dim=dims)
        active = bnorm > 0
        z = self._precondition(r)
        p = z.clone()
        rz = (r * z).sum(dims)
        for it in range(self.cg_maxiter):
            if not bool(active.any()):
                break
            Ap = self.hvp(p)
            pAp = (p * Ap).sum(dims)
            neg = active & (pAp <= 0)
            if bool(neg.any()):
                bad = torch.nonzero(neg).flatten().tolist()
                raise NotAMinimumError(
                    f"q is not a minimum: conjugate gradients met non-positive curvature in scene(s) {bad} "
                    f"(p·Hp = {', '.join(f'{float(pAp[s]):.4g}' for s in bad)}): the Hessian is indefinite or "
                    f"singular there")
            alpha = torch.where(active, rz / torch.where(active, pAp, torch.ones_like(pAp)), torch.zeros_like(rz))
            x = x + alpha[:, None, None, None] * p
            r = r - alpha[:, None, None, None] * Ap
            self.cg_iterations += 1
            active = active & (torch.linalg.vector_norm(r, dim=dims) > self.cg_rtol * bnorm)
            z = self._precondition(r)
            rz_new = (r * z).sum(dims)
            beta = torch.where(active, rz_new / torch.where(rz == 0, torch.ones_like(rz), rz), torch.zeros_like(rz))
            p = z + beta[:, None, None, None] * p
            rz = rz_new
        else:
            bad = torch.nonzero(active).flatten().tolist()
            raise RuntimeError(f"conjugate gradients did not reach cg_rtol={self.cg_rtol:g} in "
                               f"cg_maxiter={self.cg_maxiter} iterations in scene(s) {bad}; raise cg_maxiter or "
                               f"cg_rtol, or use method='dense'")
        return x


def _swap(bufs):
    """Put the saved buffer tensors back into their modules; returns the old ones."""
    old = [mod._buffers[name] for mod, name, _ in bufs]
    for mod, name, t in bufs:
        mod._buffers[name] = t
    return old


def mixed_vjp(model: Model, q: torch.Tensor, lam: torch.Tensor, bufs) -> list[torch.Tensor]:
    """``∂(g(q, θ)·λ)/∂θ`` for each buffer tensor θ in ``bufs`` (triples of
    :func:`grad_buffers`), by double backward through the eager energy.

    The buffers are replaced, for the call, by detached leaf copies of their
    values: the caller's graph upstream of them is never run (or freed) here;
    the gradients are returned for the caller's autograd to carry on."""
    leaves = [(mod, name, t.detach().requires_grad_(True)) for mod, name, t in bufs]
    old = _swap(leaves)
    try:
        with torch.enable_grad():
            qq = q.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(model._energy_eager(qq).sum(), qq, create_graph=True)
            ts = [t for _, _, t in leaves]
            if not g.requires_grad:
                return [torch.zeros_like(t) for t in ts]
            grads = torch.autograd.grad((g * lam).sum(), ts, allow_unused=True)
    finally:
        for (mod, name, _), o in zip(bufs, old):
            mod._buffers[name] = o
    return [torch.zeros_like(t) if d is None else d for t, d in zip(ts, grads)]


class _Attach(torch.autograd.Function):
    """Identity on ``q*`` forward; backward ``θ̄ = -(∂²E/∂θ∂q)ᵀ H⁻¹ q̄``."""

    @staticmethod
    def forward(ctx, q, solver, model, bufs, *tensors):
        ctx.solver, ctx.model, ctx.bufs = solver, model, bufs
        ctx.q = q.detach()
        return q.detach().clone()

    @staticmethod
    @once_differentiable
    def backward(ctx, gq):
        lam = ctx.solver.solve(gq)
        grads = mixed_vjp(ctx.model, ctx.q, lam, ctx.bufs)
        return (None, None, None, None, *[-d for d in grads])


def attach(model: Model, q_star: torch.Tensor, *, method: str = "auto", max_dense: int = 2000,
           eig_rtol: float = 1e-10, cg_rtol: float = 1e-10, cg_maxiter: int | None = None, certify: bool = True,
           nullspace: str = "refuse", null_rtol: float = 1e-6, max_grad_rms: float | None = 1e-4) -> torch.Tensor:
    """``q*`` joined to the autograd graph of the model's coefficients.

    Args:
        model: the :class:`~torchbundle.Model` whose energy ``q_star``
            minimises; its coefficients given as tensors with
            ``requires_grad=True`` are the parameters ``θ``.
        q_star: the minimum, (2, F, n) or (S, 2, F, n) (a batch; the model's
            per-scene coefficients (S,) give each scene its own), e.g.
            ``tb.minimize(tb.implicit.detached(model), q0, gtol=1e-10).q``.
        method, max_dense, eig_rtol, cg_rtol, cg_maxiter, certify, nullspace,
            null_rtol: the linear algebra, see :class:`HessianSolver`.
        max_grad_rms: refuse a state whose gradient RMS exceeds this (not an
            equilibrium: the derivative would be of the wrong function);
            ``None`` skips the check. The derivative's error grows with the
            state's residual gradient: solve to a tight ``gtol``.

    Returns:
        A tensor equal to ``q_star`` whose backward pass gives the
        derivatives of the equilibrium with respect to every buffer that
        requires grad. A model with none gives ``q_star`` detached.

    Raises:
        NotAMinimumError (a ValueError): the Hessian at ``q_star`` is
        indefinite or singular (checked here, before any backward pass).
        ValueError: ``q_star`` is not an equilibrium.

    ``tb.minimize(..., implicit=True)`` calls this on its result.
    """
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    q_star = model.check_state(q_star)
    if max_grad_rms is not None:
        max_grad_rms = check_number("max_grad_rms", max_grad_rms, lambda v: v > 0, "a positive number or None")
        with torch.enable_grad():
            qq = q_star.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(detached(model)._energy_eager(qq).sum(), qq)
        rms = torch.sqrt((g * g).mean(dim=(-1, -2, -3)))
        if bool((rms > max_grad_rms).any()):
            raise ValueError(f"q_star is not an equilibrium: its gradient RMS is "
                             f"{float(rms.max()):.3g} > max_grad_rms={max_grad_rms:g}; solve to a smaller gtol "
                             f"(the implicit derivative assumes dE/dq = 0)")
    bufs = grad_buffers(model)
    if not bufs:
        return q_star.detach().clone()
    solver = HessianSolver(model, q_star, method=method, max_dense=max_dense, eig_rtol=eig_rtol, cg_rtol=cg_rtol,
                           cg_maxiter=cg_maxiter, certify=certify, nullspace=nullspace, null_rtol=null_rtol)
    return _Attach.apply(q_star.detach(), solver, model, bufs, *[t for _, _, t in bufs])


implicit_equilibrium = attach


def _attach_result(model: Model, res):
    """``minimize(implicit=True)``'s end: ``res``, the solve of :func:`detached`
    ``(model)``, with ``res.q`` attached; a solve that is not a certified
    minimum raises :class:`NotAMinimumError`."""
    status = res.status if isinstance(res.status, list) else [res.status]
    if any(st != "converged" for st in status):
        raise NotAMinimumError(f"implicit=True needs a certified minimum, but the solve ended {status}: "
                               f"{res.message}")
    res.q = attach(model, res.q)
    return res


use_attach(_attach_result)


def jacobian(model: Model, q_star: torch.Tensor, params: Sequence[torch.Tensor], *,
             solver: HessianSolver | None = None, **solver_kwargs) -> list[torch.Tensor]:
    """``dq*/dp`` for each tensor ``p`` in ``params`` (tensors that require
    grad and that the model's coefficients were built from): a list of
    tensors of shape ``p.shape + q_star.shape``.

    Forward mode by the implicit function theorem, ``dq* = -H⁻¹ ∂g/∂p``: one
    Hessian solve per parameter entry; ``∂g/∂p`` by reverse mode twice (the
    gradient ``(∂g/∂p)ᵀu`` is linear in a dummy ``u``; its gradient in ``u``
    is the column). ``solver``: a :class:`HessianSolver` at ``q_star`` to
    reuse (else one is built with ``solver_kwargs``)."""
    q_star = model.check_state(q_star).detach()
    params = list(params)
    for i, p in enumerate(params):
        if not isinstance(p, torch.Tensor) or not p.requires_grad:
            raise TypeError(f"params[{i}] must be a tensor with requires_grad=True, got {p!r}")
    if solver is None:
        solver = HessianSolver(model, q_star, **solver_kwargs)
    out = []
    with torch.enable_grad():
        qq = q_star.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(model._energy_eager(qq).sum(), qq, create_graph=True)
        u = torch.zeros_like(g, requires_grad=True)
        hs = torch.autograd.grad((g * u).sum(), params, create_graph=True, allow_unused=True)
        for p, h in zip(params, hs):
            cols = []
            for i in range(p.numel()):
                if h is None or not h.requires_grad:
                    cols.append(torch.zeros_like(q_star))
                    continue
                (dg,) = torch.autograd.grad(h.reshape(-1)[i], u, retain_graph=True, allow_unused=True)
                cols.append(torch.zeros_like(q_star) if dg is None else -solver.solve(dg))
            out.append(torch.stack(cols).reshape(p.shape + q_star.shape))
    return out


__all__ = ["attach", "implicit_equilibrium", "jacobian", "refine", "detached", "grad_buffers", "HessianSolver",
           "NotAMinimumError", "mixed_vjp"]


def refine(model: Model, q: torch.Tensor, *, steps: int = 3, gtol: float = 1e-13, **solver_kwargs):
    """Newton steps ``q <- q - H⁻¹ g`` from a state near a minimum, with the
    same dense or CG solves (:class:`HessianSolver`, certified at each step),
    until the gradient RMS is ``<= gtol`` or ``steps`` are taken. Returns
    ``(q, grad_rms)``. For a tight equilibrium before :func:`attach` (the
    derivative's error follows the residual gradient) where L-BFGS stops
    short (SciPy's relative-reduction test); a full step, no line search:
    start from a converged solve. With ``nullspace="project"`` the default
    ``eig_rtol`` is 1e-6: near a minimum on a symmetry orbit the flat
    direction's eigenvalue is of the order of the gradient, of either sign."""
    steps = check_number("steps", steps, lambda v: v >= 0, "an integer >= 0", integer=True)
    if solver_kwargs.get("nullspace") == "project":
        # away from the minimum the flat direction's eigenvalue is O(|g|), of either sign:
        # a looser threshold keeps it flat during the steps (attach then checks at the end)
        solver_kwargs.setdefault("eig_rtol", 1e-6)
    m = detached(model)
    q = m.check_state(q).detach().clone()
    rms = None
    for i in range(steps + 1):
        _, g = m.energy_and_grad(q)
        rms = torch.sqrt((g * g).mean(dim=(-1, -2, -3)))
        if bool((rms <= gtol).all()) or i == steps:
            break
        q = q - HessianSolver(m, q, **solver_kwargs).solve(g, check_null=False)
    return q, rms
