"""The Hessian as an operator, its per-filament block preconditioner, and
the lowest eigenvalue from them: the linear algebra every matrix-free
solver and certificate shares.

* :class:`HessianOperator` -- ``v -> H v`` at a fixed state by double
  backward (autograd only): the gradient graph is built once and each
  product is one backward pass through it.
* :class:`BlockPreconditioner` -- the dense ``2n x 2n`` diagonal block of
  every filament, read off ``colours x 2n`` batched products with a
  distance-1 colouring of the filaments (no two neighbours share a colour,
  so a probe's response in filament ``f`` is the column of ``f``'s own
  block), and applied as ``|B_f|^-1`` (eigenvalues by magnitude, floored):
  symmetric positive definite even where ``H`` is not.
* :func:`lowest_eigenpair` -- the lowest eigenvalue by LOBPCG on those
  products, preconditioned by the blocks.

Why the blocks: in angle coordinates a filament's nodes are cumulative
sums of its edges, so its own block of ``H`` is dense and carries the stiff
part (bending, the clamp, the pull of the neighbours' springs on every node
after an edge); filaments couple only to their lattice neighbours. With the
blocks inverted, conjugate gradients need a number of products that does
not grow with n (docs/solvers.md, "Scale").
"""
from __future__ import annotations

import math
import time

import numpy as np
import torch

from .hessian import PRODUCT_MEMORY, batched_products, distance1_colouring, filament_graph, probe_chunk


class HessianOperator:
    """Hessian-vector products ``v -> H v`` of one scene of ``model`` at a fixed ``q``.

    Args:
        model: a :class:`~torchbundle.Model`; its eager energy is
            differentiated twice (a compiled graph has no double backward).
        q: (2, F, n) state.
        grad: also return the gradient at ``q`` (:attr:`gradient`), which the
            graph computes anyway.

    ``products`` counts the products taken. ``matvec`` takes and returns
    tensors of the model's dtype on its device, of shape (2, F, n) or (N,).
    """

    def __init__(self, model, q: torch.Tensor):
        self.model = model
        self.shape = tuple(q.shape)
        self.size = int(q.numel())
        self.products = 0
        with torch.enable_grad():
            self._q = q.detach().clone().requires_grad_(True)
            e = model._energy_eager(self._q).sum()
            (self._g,) = torch.autograd.grad(e, self._q, create_graph=True)
        self.energy = e.detach()
        self.gradient = self._g.detach()
        if not self._g.requires_grad:  # an energy linear in q: H = 0
            self._g = None

    def matvec(self, v: torch.Tensor) -> torch.Tensor:
        """``H v`` for v of shape (2, F, n) or flat (N,), same shape back."""
        v = torch.as_tensor(v, dtype=self._q.dtype, device=self._q.device)
        self.products += 1
        if self._g is None:
            return torch.zeros_like(v)
        with torch.enable_grad():
            (hv,) = torch.autograd.grad(self._g, self._q, grad_outputs=v.reshape(self.shape), retain_graph=True)
        return hv.detach().reshape(v.shape)

    __call__ = matvec

    def dense(self) -> torch.Tensor:
        """The (N, N) Hessian, column by column (only for small models)."""
        eye = torch.eye(self.size, dtype=self._q.dtype, device=self._q.device)
        h = torch.stack([self.matvec(eye[i]) for i in range(self.size)], dim=1)
        return 0.5 * (h + h.T)

    def linear_operator(self):
        """A SciPy :class:`~scipy.sparse.linalg.LinearOperator` of shape (N, N) on float64 arrays."""
        from scipy.sparse.linalg import LinearOperator

        def mv(x):
            x = np.asarray(x, dtype=np.float64)
            if x.ndim == 2:
                return np.stack([mv(c) for c in x.T], axis=1)
            return self.matvec(torch.from_numpy(x.copy())).cpu().numpy().astype(np.float64)

        return LinearOperator((self.size, self.size), matvec=mv, matmat=mv, rmatvec=mv, dtype=np.float64)


class BlockPreconditioner:
    """``|B_f|^-1`` for the diagonal ``2n x 2n`` Hessian block ``B_f`` of every filament.

    Args:
        model: a one-scene :class:`~torchbundle.Model`.
        floor: eigenvalues of a block are used by magnitude and raised to at
            least ``floor`` times the largest magnitude over all blocks, so
            near-zero modes (a filament's free turn about its axis) do not
            make the preconditioned system singular.

    :meth:`update` forms the blocks at a state (``colours x 2n`` products);
    :meth:`apply` is ``z = M^-1 r``; :attr:`lowest` is the lowest eigenvalue
    of any block (a block below zero means ``H`` is indefinite).
    """

    def __init__(self, model, *, floor: float = 1e-8, memory: int = PRODUCT_MEMORY):
        lat = model.lattice
        self.model = model
        self.F, self.n = lat.num_filaments, lat.n
        self.floor = float(floor)
        self.memory = int(memory)
        self.colour = distance1_colouring(filament_graph(lat)) if self.F else np.zeros(0, np.int64)
        self.colours = int(self.colour.max()) + 1 if self.F else 0
        self.products = 0
        self.updates = 0
        self._V = self._w = None
        self._lifted_ok = None  # unchecked
        self.lowest = math.inf

    @property
    def products_per_update(self) -> int:
        return self.colours * 2 * self.n

    def _probes(self, dtype, device) -> torch.Tensor:
        F, n, C = self.F, self.n, self.colours
        P = torch.zeros((C, 2, n, 2, F, n), dtype=dtype, device=device)
        k = torch.arange(n, device=device)
        for f in range(F):
            c = int(self.colour[f])
            for a in range(2):
                P[c, a, k, a, f, k] = 1.0
        return P.reshape(C * 2 * n, 2, F, n)

    def blocks(self, q: torch.Tensor, deadline: float | None = None) -> torch.Tensor:
        """The symmetric diagonal blocks at ``q``, (F, 2n, 2n), rows and columns ordered (angle, node)."""
        F, n, C = self.F, self.n, self.colours
        HV = batched_products(self.model, q, self._probes(q.dtype, q.device), memory=self.memory, deadline=deadline)
        self.products += HV.shape[0]
        HV = HV.reshape(C, 2, n, 2, F, n)  # [c, a, k | a', f, k'] = H[(a', f, k'), (a, f_c, k)]
        idx = torch.as_tensor(self.colour, device=q.device)
        # for filament f: column (a, k) of its block is HV[colour[f], a, k, :, f, :]
        B = HV[idx, :, :, :, torch.arange(F, device=q.device), :]  # (F, a, k, a', k')
        B = B.reshape(F, 2 * n, 2 * n).transpose(-1, -2)
        return 0.5 * (B + B.transpose(-1, -2))

    @property
    def lifted(self) -> bool:
        """Whether the blocks come from the banded lifted Hessian (:func:`lifted_blocks`),
        which takes fewer products than probing the angles directly when ``2n > 3 x 8``."""
        return self._lifted_ok is not False and self.colours * LEAVES * PHASES + 1 < self.products_per_update

    def update(self, q: torch.Tensor, deadline: float | None = None) -> None:
        if self.lifted:
            B, p = lifted_blocks(self.model, q, self.colour, memory=self.memory, deadline=deadline)
            self.products += p
            if self._lifted_ok is None:
                self._lifted_ok = self._check(q, B)
                if not self._lifted_ok:
                    B = self.blocks(q, deadline)
        else:
            B = self.blocks(q, deadline)
        w, V = torch.linalg.eigh(B)
        self.lowest = float(w.min()) if w.numel() else math.inf
        mag = w.abs()
        top = float(mag.max()) if mag.numel() else 1.0
        self._inv = 1.0 / mag.clamp_min(self.floor * max(top, 1e-300))
        self._V, self._w = V, w
        self.updates += 1

    @property
    def scale(self) -> float:
        """The largest block eigenvalue in magnitude: at least every diagonal entry of ``|H|``."""
        return float(self._w.abs().max()) if self._w.numel() else 1.0

    def lowest_mode(self) -> torch.Tensor:
        """The eigenvector (2, F, n) of the lowest block eigenvalue, zero outside its filament."""
        F, n = self.F, self.n
        f, j = divmod(int(torch.argmin(self._w)), 2 * n)
        v = torch.zeros((F, 2 * n), dtype=self._V.dtype, device=self._V.device)
        v[f] = self._V[f, :, j]
        return v.reshape(F, 2, n).permute(1, 0, 2).contiguous()

    def _check(self, q: torch.Tensor, B: torch.Tensor) -> bool:
        """One product with a random vector on the filaments of colour 0 against
        the blocks: a custom term that couples leaves beyond ``BAND`` slices
        makes the lifted blocks wrong, and the direct probes are used instead."""
        F, n = self.F, self.n
        gen = torch.Generator().manual_seed(1234)
        v = torch.randn((2, F, n), generator=gen, dtype=torch.float64).to(dtype=q.dtype, device=q.device)
        sel = torch.as_tensor(self.colour == 0, device=q.device)
        v[:, ~sel] = 0.0
        self.products += 1
        hv = batched_products(self.model, q, v[None], memory=self.memory)[0]
        x = v.permute(1, 0, 2).reshape(F, 2 * n, 1)
        got = (B @ x).reshape(F, 2, n).permute(1, 0, 2)
        ref, got = hv[:, sel], got[:, sel]
        scale = float(ref.abs().max() + got.abs().max()) + 1e-300
        return float((ref - got).abs().max()) <= max(1e-9, 1e4 * torch.finfo(q.dtype).eps) * scale

    def apply(self, r: torch.Tensor) -> torch.Tensor:
        """``M^-1 r`` for r of shape (2, F, n)."""
        F, n = self.F, self.n
        x = r.reshape(2, F, n).permute(1, 0, 2).reshape(F, 2 * n, 1)
        y = self._V @ (self._inv[..., None] * (self._V.transpose(-1, -2) @ x))
        return y.reshape(F, 2, n).permute(1, 0, 2).reshape(r.shape)

    __call__ = apply


def lowest_eigenpair(op: HessianOperator, prec: BlockPreconditioner | None = None, *, k: int = 2,
                     tol: float = 1e-6, max_iter: int = 300, v0: torch.Tensor | None = None,
                     deadline: float | None = None, seed: int = 0):
    """The lowest eigenvalue of ``H`` and its eigenvector (:func:`lowest_eigenpairs`
    with a block of ``k`` vectors: two by default, since a degenerate pair, the
    buckling mode in two planes, converges faster as a block). Returns
    ``(lam, vec, residual, iterations)``: ``lam`` is a Rayleigh quotient, so
    ``lambda_min <= lam`` always, and some eigenvalue lies within ``residual``
    of it."""
    w, V, res, its = lowest_eigenpairs(op, prec, 1, block=k, tol=tol, max_iter=max_iter, v0=v0,
                                       deadline=deadline, seed=seed)
    return float(w[0]), V[:, 0], float(res[0]), its


def lowest_eigenpairs(op: HessianOperator, prec: BlockPreconditioner | None = None, k: int = 1, *,
                      block: int | None = None, tol: float = 1e-6, max_iter: int = 300,
                      v0: torch.Tensor | None = None, deadline: float | None = None, seed: int = 0):
    """The ``k`` lowest eigenpairs of ``H`` by LOBPCG (SciPy) on Hessian-vector
    products, preconditioned by the blocks, iterating ``block >= k`` vectors
    (default ``k + 1``).

    Returns ``(w, V, residuals, iterations)``: ``w`` (k,) ascending Rayleigh
    quotients, ``V`` (N, k) unit vectors, ``residuals[i] = ||H v_i - w_i v_i||``.
    ``tol`` is the residual LOBPCG aims at, relative to the Hessian's scale
    (its largest block eigenvalue, or a probe's largest entry). Raises
    :class:`TimeoutError` once ``deadline`` has passed."""
    from scipy.sparse.linalg import LinearOperator, lobpcg

    N = op.size
    block = max(k + 1, 2) if block is None else max(block, k)
    block = max(1, min(block, N - 1)) if N > 1 else 1
    dt = op._q.dtype

    def mv(x):
        if deadline is not None and time.perf_counter() > deadline:
            raise TimeoutError("time limit reached while certifying")
        x = np.asarray(x, dtype=np.float64)
        cols = x.reshape(N, -1)
        out = np.empty_like(cols)
        for j in range(cols.shape[1]):
            out[:, j] = op.matvec(torch.from_numpy(np.ascontiguousarray(cols[:, j])).to(dt)).cpu().double().numpy()
        return out.reshape(x.shape)

    if N <= 5 * block:  # LOBPCG needs N well above the block size: tiny problems densely
        H = mv(np.eye(N))
        w, V = np.linalg.eigh(0.5 * (H + H.T))
        return w[:k], V[:, :k], np.zeros(k), 1
    A = LinearOperator((N, N), matvec=mv, matmat=mv, dtype=np.float64)
    M = None
    if prec is not None and prec._V is not None:
        def pv(x):
            x = np.asarray(x, dtype=np.float64)
            cols = x.reshape(N, -1)
            out = np.empty_like(cols)
            for j in range(cols.shape[1]):
                r = torch.from_numpy(np.ascontiguousarray(cols[:, j])).to(dt).reshape(op.shape)
                out[:, j] = prec.apply(r).reshape(-1).cpu().double().numpy()
            return out.reshape(x.shape)

        M = LinearOperator((N, N), matvec=pv, matmat=pv, dtype=np.float64)
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((N, block))
    if v0 is not None:
        X[:, 0] = v0.detach().reshape(-1).cpu().double().numpy()
    scale = _scale(op, prec)
    import warnings

    with warnings.catch_warnings():  # a residual above tol is reported by the caller, from the returned residual
        warnings.simplefilter("ignore", UserWarning)
        w, V, hist = lobpcg(A, X, M=M, largest=False, tol=tol * scale, maxiter=max_iter,
                            retResidualNormsHistory=True)
    order = np.argsort(w)[:k]
    V = V[:, order] / np.linalg.norm(V[:, order], axis=0)
    AV = mv(V)
    lam = np.einsum("ij,ij->j", V, AV)
    res = np.linalg.norm(AV - V * lam, axis=0)
    return lam, V, res, len(hist)


def _scale(op: HessianOperator, prec: BlockPreconditioner | None) -> float:
    """The Hessian's largest diagonal entry in magnitude (from the blocks when at hand)."""
    if prec is not None and prec._V is not None:
        return prec.scale
    e0 = torch.zeros(op.size, dtype=op._q.dtype, device=op._q.device)
    e0[0] = 1.0
    return max(float(op.matvec(e0).abs().max()), 1e-300)


# -- the blocks through the lifted energy -------------------------------------
# Every term sees the state through Geometry's q, tc (tangents) and xc (nodes
# 1..n); xc_before is xc - r tc. As a function of these "leaves" taken as
# independent variables, the energy's Hessian is banded along a filament:
# each term couples the leaves of one slice k and its neighbours k +- 1 (a
# joint's two tangents, a cell's two slices). The dense angle block of a
# filament is then W^T A W + D, with A the banded leaf block, W = d(leaves)/dq
# (the identity for q, the tangent Jacobian T_k for tc, and r sum_{s<=k} T_s
# for xc: the cumulative sum) and D the 2x2 blocks of the tangents' second
# derivatives weighted by the leaf gradient. Probing A takes
# colours x 8 leaf components x 3 node phases products, independent of n,
# against colours x 2n for probing the angle blocks directly.
LEAVES = 8          # q (2), tc (3), tcum (3)
BAND = 1            # the leaf Hessian couples slice k with k - 1, k, k + 1
PHASES = 2 * BAND + 1


def lifted_energy(model, Q, TC, TCUM) -> torch.Tensor:
    """The model's energy with the angles, the tangents and their cumulative sums as independent inputs."""
    from ..geometry import Geometry

    geom = Geometry.__new__(Geometry)
    geom.q, geom.lattice = Q, model.lattice
    geom._t = geom._x = None
    geom.tc, geom._tcum = TC, TCUM
    geom.xc = TCUM * model.lattice.r + model.lattice.base.t()[..., None]
    geom.xc_before = geom.xc - model.lattice.r * TC
    total = Q.new_zeros(Q.shape[:-3])
    for t in model.terms:
        total = total + t.energy(geom)
    return total


def _leaves(model, q):
    from ..geometry import tangent_components

    tc = tangent_components(q)
    return q, tc, torch.cumsum(tc, dim=-1)


def lifted_blocks(model, q: torch.Tensor, colour: np.ndarray, *, memory: int = PRODUCT_MEMORY,
                  deadline: float | None = None) -> tuple[torch.Tensor, int]:
    """The diagonal angle blocks of the Hessian at ``q``, (F, 2n, 2n) ordered
    (angle, node), from the banded Hessian of :func:`lifted_energy`; and the
    number of products taken. Exact when every term couples leaves within
    ``BAND`` slices of each other (all built-in terms); :class:`BlockPreconditioner`
    checks that once against a direct product."""
    F, n = q.shape[-2], q.shape[-1]
    dt, dev = q.dtype, q.device
    C = int(colour.max()) + 1
    q = q.detach()
    q0, tc0, xc0 = _leaves(model, q)
    # probes: (C, LEAVES, PHASES) -> unit vectors on leaf component a at nodes k = j mod PHASES of colour c
    P = torch.zeros((C, LEAVES, PHASES, LEAVES, F, n), dtype=dt, device=dev)
    col = torch.as_tensor(colour, device=dev)
    kk = torch.arange(n, device=dev)
    for c in range(C):
        fs = torch.nonzero(col == c).flatten()
        for a in range(LEAVES):
            for j in range(PHASES):
                ks = kk[kk % PHASES == j]
                P[c, a, j, a, fs[:, None], ks[None, :]] = 1.0
    P = P.reshape(-1, LEAVES, F, n)
    chunk = min(P.shape[0], probe_chunk(2 * F * n, q.element_size(), memory))
    out = []
    with torch.enable_grad():
        for i in range(0, P.shape[0], chunk):
            if deadline is not None and time.perf_counter() > deadline:
                raise TimeoutError("time limit reached while forming the preconditioner")
            V = P[i:i + chunk]
            m = V.shape[0]
            Q = q0.expand((m,) + q0.shape).clone().requires_grad_(True)
            TC = tc0.detach().expand((m,) + tc0.shape).clone().requires_grad_(True)
            XC = xc0.detach().expand((m,) + xc0.shape).clone().requires_grad_(True)
            e = lifted_energy(model, Q, TC, XC).sum()
            gs = torch.autograd.grad(e, (Q, TC, XC), create_graph=True, allow_unused=True)
            dot = sum(((g * v).sum() for g, v in zip(gs, (V[:, :2], V[:, 2:5], V[:, 5:])) if g is not None
                       and g.requires_grad), Q.new_zeros(()))
            if not dot.requires_grad:
                out.append(torch.zeros_like(V))
                continue
            hs = torch.autograd.grad(dot, (Q, TC, XC), allow_unused=True)
            hv = torch.cat([torch.zeros_like(x) if h is None else h for h, x in zip(hs, (Q, TC, XC))], dim=1)
            out.append(hv.detach())
    R = torch.cat(out).reshape(C, LEAVES, PHASES, LEAVES, F, n)  # [c, a, j, b, f, l] = A[(b, f, l), (a, f, k)]
    Rf = R[col, :, :, :, torch.arange(F, device=dev), :]          # (F, a, j, b, l)
    # the banded leaf block A[f, k, d] (b, a): rows (b, k + d), column (a, k)
    A = torch.zeros((F, n, 2 * BAND + 1, LEAVES, LEAVES), dtype=dt, device=dev)
    for d in range(-BAND, BAND + 1):
        lo, hi = max(0, -d), min(n, n - d)
        k = kk[lo:hi]
        if hi > lo:
            A[:, lo:hi, d + BAND] = Rf[:, :, k % PHASES, :, k + d].permute(1, 0, 3, 2)
    # the leaf gradient and the tangent derivatives at q
    with torch.enable_grad():
        Q = q0.clone().requires_grad_(True)
        TC = tc0.detach().clone().requires_grad_(True)
        XC = xc0.detach().clone().requires_grad_(True)
        gs = torch.autograd.grad(lifted_energy(model, Q, TC, XC), (TC, XC), allow_unused=True)
    gT = torch.zeros_like(tc0) if gs[0] is None else gs[0]
    gX = torch.zeros_like(xc0) if gs[1] is None else gs[1]
    lam = gT + torch.flip(torch.cumsum(torch.flip(gX, (-1,)), -1), (-1,))  # (3, F, n): weight of t_s
    T, D = _tangent_derivatives(q, lam)   # T (F, n, 3, 2); D (F, n, 2, 2)
    B = _congruence(A, T)              # (F, n, 2, n, 2): [f, s, α, u, β]
    idx = torch.arange(n, device=dev)
    B[:, idx, :, idx, :] += D.permute(1, 0, 2, 3)
    B = B.permute(0, 2, 1, 4, 3).reshape(F, 2 * n, 2 * n)  # rows (α, s), columns (β, u)
    return 0.5 * (B + B.transpose(-1, -2)), int(P.shape[0]) + 1


def _tangent_derivatives(q, lam):
    """``T[f, k] = dt_k / d(θ_k, φ_k)`` (3 x 2) and ``D[f, k] = d²(λ_k·t_k)/dq_k²`` (2 x 2), by autograd."""
    from ..geometry import tangent_components

    with torch.enable_grad():
        qq = q.detach().clone().requires_grad_(True)
        t = tangent_components(qq)  # (3, F, n)
        T = torch.stack([torch.autograd.grad(t[i].sum(), qq, retain_graph=True)[0] for i in range(3)])  # (3, 2, F, n)
        (g,) = torch.autograd.grad((lam.detach() * t).sum(), qq, create_graph=True)
        rows = []
        for a in range(2):
            e = torch.zeros_like(qq)
            e[a] = 1.0
            (h,) = torch.autograd.grad((g * e).sum(), qq, retain_graph=True)
            rows.append(h)  # d/dq_a of g: (2, F, n) = D[:, a]
    D = torch.stack(rows, dim=1).detach()  # (2 β, 2 α, F, n) -> D[α, β] symmetric
    return T.detach().permute(2, 3, 0, 1), D.permute(2, 3, 1, 0)


CONGRUENCE_MEMORY = 64 * 2**20  # bytes of the temporaries W and A W a chunk of filaments may hold


def _congruence(A, T):
    """``W^T A W`` per filament, (F, n, 2, n, 2), with W the leaves' Jacobian in the angles:
    W[(k, q), (s, ·)] = δ_ks I, W[(k, t), (s, ·)] = δ_ks T_k, W[(k, c), (s, ·)] = T_s [s <= k] (c: the cumulative sum).

    ``A W`` is dense in s (through the cumulative part); ``W^T (A W)`` is then
    read off its three parts without a dense product: the q part directly,
    the t part through ``T_s``, the cumulative part through ``T_s`` and a sum
    over ``k >= s``, so a block costs O(n^2), not O(n^3). Filaments are taken
    in chunks whose temporaries stay within ``CONGRUENCE_MEMORY``."""
    F, n = T.shape[0], T.shape[1]
    per = 2 * LEAVES * n * 2 * n * T.element_size()  # W and A W of one filament
    chunk = max(1, CONGRUENCE_MEMORY // per)
    return torch.cat([_congruence_chunk(A[f:f + chunk], T[f:f + chunk]) for f in range(0, F, chunk)])


def _congruence_chunk(A, T):
    F, n = T.shape[0], T.shape[1]
    dt = T.dtype
    eye = torch.eye(2, dtype=dt, device=T.device).expand(F, n, 2, 2)
    W = torch.zeros((F, n, LEAVES, n, 2), dtype=dt, device=T.device)  # (F, k, leaf, s, α)
    idx = torch.arange(n, device=T.device)
    W[:, idx, :2, idx, :] = eye.permute(1, 0, 2, 3)
    W[:, idx, 2:5, idx, :] = T.permute(1, 0, 2, 3)
    tri = (idx[None, :] <= idx[:, None]).to(dt)                     # [k, s] = s <= k
    W[:, :, 5:, :, :] = tri[None, :, None, :, None] * T.permute(0, 2, 1, 3)[:, None]  # (F, k, 3, s, 2)
    # Z = A W: Z[f, l, b] = Σ_d Σ_a A[f, l - d, d, b, a] W[f, l - d, a]
    Z = torch.zeros_like(W)
    for d in range(-BAND, BAND + 1):
        lo, hi = max(0, -d), min(n, n - d)   # column nodes k in [lo, hi): rows l = k + d
        if hi <= lo:
            continue
        Z[:, lo + d:hi + d] += torch.einsum("fkba,fkasz->fkbsz", A[:, lo:hi, d + BAND], W[:, lo:hi])
    del W
    # W^T Z: [s, α | u, β] = Zq[s, α] + Σ_c T_s[c, α] (Zt[s, c] + Σ_{k >= s} Zc[k, c])
    tail = torch.flip(torch.cumsum(torch.flip(Z[:, :, 5:], (1,)), 1), (1,))
    return Z[:, :, :2] + torch.einsum("fsca,fscub->fsaub", T, Z[:, :, 2:5] + tail)
