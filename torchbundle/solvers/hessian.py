"""The exact Hessian of a model, assembled as a sparse matrix from a few
batched Hessian-vector products.

Why this works (docs/model.md, "Solvers"): the nodes are cumulative sums of
the tangents, so the Hessian in the angles is dense *along* a filament, but
two filaments are coupled only through terms that touch both: springs and
non-overlap cells join neighbours in the lattice, and every other built-in
term acts on one filament at a time. The Hessian is therefore block-sparse
with dense ``2n x 2n`` blocks for each pair of neighbouring filaments (and
each filament with itself).

Colour the filaments so that no two of one colour are neighbours or share a
neighbour (a distance-2 colouring of the lattice's graph). One probe vector
per colour and per angle ``(a, k)`` of a filament -- the unit vector in
angle ``(a, k)`` of every filament of the colour -- then returns, in each
filament ``g``, exactly one column of the block ``H[g, f]`` for the one
filament ``f`` of that colour next to ``g``. ``colours x 2n`` products give
the whole Hessian; on the 5 x 15 bundle that is 15 colours, far fewer than
the ``2 F n`` products of a dense Hessian. The products are batched
(``torch.autograd.grad(..., is_grads_batched=True)``), on the eager energy:
a compiled graph has no double backward.

A term that couples other filaments (a custom term, :class:`Containment`'s
sheath) breaks the pattern; :meth:`HessianAssembler.assemble` checks one
product against the assembled matrix and, when they differ, falls back to
treating every filament as coupled (the dense Hessian, ``2 F n`` products).
"""
from __future__ import annotations


import time

import numpy as np
import scipy.sparse as sp
import torch

from ..model import Model


# A double-backward graph of the energy holds about this many arrays of the
# state's size per scene of the batch (an estimate, for bounding memory).
GRAPH_ARRAYS = 64
# Bytes one chunk of batched products may hold. Small on purpose: a batch
# gains only while its arrays stay in cache (docs/solvers.md, "Scale"), and a
# chunk is the granularity at which the time limit is checked.
PRODUCT_MEMORY = 8 * 2**20


def probe_chunk(N: int, itemsize: int, memory: int = PRODUCT_MEMORY) -> int:
    """How many products one batch may hold within ``memory`` bytes."""
    return max(1, int(memory) // max(1, GRAPH_ARRAYS * N * itemsize))


def batched_products(model, q: torch.Tensor, V: torch.Tensor, *, memory: int = PRODUCT_MEMORY,
                     deadline: float | None = None) -> torch.Tensor:
    """``H(q) v`` for each row of ``V`` (P, 2, F, n), (P, 2, F, n).

    The state is repeated along a batch dimension and the energy of the batch
    differentiated twice; ``memory`` bounds the bytes one chunk's graph holds
    (:func:`probe_chunk`). With a ``deadline`` (``time.perf_counter()`` value) a
    :class:`TimeoutError` is raised between chunks once it has passed.
    (The same cost as ``is_grads_batched``, without its vmap machinery.)"""
    chunk = min(V.shape[0], probe_chunk(int(q.numel()), q.element_size(), memory))
    out = []
    with torch.enable_grad():
        for i in range(0, V.shape[0], chunk):
            if deadline is not None and time.perf_counter() > deadline:
                raise TimeoutError("time limit reached during batched Hessian-vector products")
            block = V[i:i + chunk].to(dtype=q.dtype, device=q.device)
            Q = q.detach().expand((block.shape[0],) + tuple(q.shape)).clone().requires_grad_(True)
            (G,) = torch.autograd.grad(model._energy_eager(Q).sum(), Q, create_graph=True)
            if not G.requires_grad:  # an energy linear in q
                out.append(torch.zeros_like(block))
                continue
            (hv,) = torch.autograd.grad((G * block).sum(), Q)
            out.append(hv.detach())
    return torch.cat(out)



def filament_graph(lattice) -> list[set[int]]:
    """Neighbours of each filament: joined by a spring pair or sharing a cell."""
    F = lattice.num_filaments
    adj: list[set[int]] = [set() for _ in range(F)]
    for a, b in lattice.pairs.tolist():
        if a != b:
            adj[a].add(b)
            adj[b].add(a)
    for cell in lattice.cells.tolist():
        for a in cell:
            for b in cell:
                if a != b:
                    adj[a].add(b)
    return adj


def distance2_colouring(adj: list[set[int]]) -> np.ndarray:
    """A greedy colouring in which filaments of one colour are neither
    neighbours nor share a neighbour (largest closed neighbourhood first)."""
    F = len(adj)
    closed = [adj[f] | {f} for f in range(F)]
    return greedy_colouring([set().union(*(closed[g] for g in closed[f])) - {f} for f in range(F)])


def distance1_colouring(adj: list[set[int]]) -> np.ndarray:
    """A greedy colouring in which neighbours differ (largest degree first):
    enough to read each filament's own Hessian block (:mod:`.operators`)."""
    return greedy_colouring(adj)


def greedy_colouring(conflicts: list[set[int]]) -> np.ndarray:
    """Colour ``f`` unlike every ``g`` in ``conflicts[f]``, most conflicts first, smallest colour free."""
    colour = np.full(len(conflicts), -1, dtype=np.int64)
    for f in sorted(range(len(conflicts)), key=lambda f: -len(conflicts[f])):
        used = {int(colour[g]) for g in conflicts[f] if colour[g] >= 0}
        c = 0
        while c in used:
            c += 1
        colour[f] = c
    return colour


def products_per_assembly(model: Model) -> int:
    """The Hessian-vector products one :class:`HessianAssembler` assembly of
    ``model`` takes (colours x 2n), without building its probes and index
    arrays (what ``auto`` needs to choose a method)."""
    lat = model.lattice
    return (int(distance2_colouring(filament_graph(lat)).max()) + 1) * 2 * lat.n if lat.num_filaments else 0


class HessianAssembler:
    """The exact Hessian of one scene of ``model`` at any state, as a SciPy
    CSR matrix, from ``colours x 2n`` batched Hessian-vector products.

    Args:
        model: a one-scene :class:`~torchbundle.Model` (unbatched coefficients).
        dense: treat every filament as coupled to every other (``2 F n``
            products), for terms that couple filaments beyond the lattice's
            neighbours. Chosen automatically after a failed check.
        memory: the bytes one batch of products may hold
            (:func:`probe_chunk`; it bounds the batch's graph,
            not the result).
    """

    def __init__(self, model: Model, *, dense: bool = False, memory: int | None = None):
        if model.batch_size() is not None:
            raise ValueError("HessianAssembler takes a one-scene model; use model.select(s) for scene s")
        self.model = model
        lat = model.lattice
        self.F, self.n = lat.num_filaments, lat.n
        self.N = 2 * self.F * self.n
        self.memory = int(PRODUCT_MEMORY if memory is None else memory)
        self.products = 0
        self.checked = False
        self.deadline: float | None = None
        self._build(dense)

    def _build(self, dense: bool) -> None:
        F, n = self.F, self.n
        if dense:
            adj = [set(range(F)) - {f} for f in range(F)]
        else:
            adj = filament_graph(self.model.lattice)
        self.dense = dense
        colour = distance2_colouring(adj) if not dense else np.arange(F)
        self.colours = int(colour.max()) + 1 if F else 0
        self.colour = colour
        m2 = 2 * n
        # probes: (colours * 2n, 2, F, n); probe (c, a, k) is 1 at angle (a, k) of every filament of colour c
        probes = torch.zeros((self.colours, 2, n, 2, F, n), dtype=torch.float64)
        for f in range(F):
            c = int(colour[f])
            for a in range(2):
                probes[c, a, torch.arange(n), a, f, torch.arange(n)] = 1.0
        self.probes = probes.reshape(self.colours * m2, 2, F, n)
        # (row, col) of every assembled entry, and where its value sits in the products
        rows, cols, src = [], [], []
        ja, jk = np.divmod(np.arange(m2), n)            # probe j = (a, k)
        ra, rk = ja, jk                                  # response row (a', k') has the same layout
        for f in range(F):
            c = int(colour[f])
            for g in sorted(adj[f] | {f}):
                # block H[g, f]: rows (a', g, k'), columns (a, f, k); value at products[c*2n + j, a', g, k']
                r = (ra[:, None] * F * n + g * n + rk[:, None]) * np.ones((1, m2), dtype=np.int64)   # (2n rows, 2n cols)
                cc = np.ones((m2, 1), dtype=np.int64) * (ja[None, :] * F * n + f * n + jk[None, :])
                s = ((c * m2 + np.arange(m2))[None, :] * (2 * F * n)
                     + (ra[:, None] * F * n + g * n + rk[:, None]))
                rows.append(r.ravel())
                cols.append(cc.ravel())
                src.append(s.ravel())
        self._rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        self._cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
        self._src = torch.as_tensor(np.concatenate(src) if src else np.zeros(0, np.int64))

    @property
    def num_products(self) -> int:
        """Hessian-vector products per assembly."""
        return int(self.probes.shape[0])

    def products_at(self, q: torch.Tensor, V: torch.Tensor) -> torch.Tensor:
        """``H(q) v`` for each row ``v`` of ``V`` (P, 2, F, n), batched, (P, 2, F, n) (:func:`batched_products`).
        Raises :class:`TimeoutError` between chunks once :attr:`deadline` (a
        ``time.perf_counter()`` value, None by default) has passed."""
        self.products += V.shape[0]
        return batched_products(self.model, q, V, memory=self.memory, deadline=self.deadline)

    def assemble(self, q: torch.Tensor, check: bool = True) -> sp.csr_matrix:
        """The symmetric (N, N) Hessian at ``q`` (2, F, n), float64 CSR.

        ``check``: compare one product with a random vector against the
        matrix the first time, and re-assemble densely (for good) if the
        coupling pattern was wrong."""
        q = q.detach()
        hv = self.products_at(q, self.probes)
        vals = hv.reshape(-1).cpu().to(torch.float64)[self._src].numpy()
        H = sp.coo_matrix((vals, (self._rows, self._cols)), shape=(self.N, self.N)).tocsr()
        H = ((H + H.T) * 0.5).tocsr()
        if check and not self.dense and not self.checked:
            gen = torch.Generator().manual_seed(1234)
            v = torch.randn((1, 2, self.F, self.n), generator=gen, dtype=torch.float64)
            ref = self.products_at(q, v)[0].reshape(-1).cpu().to(torch.float64).numpy()
            got = H @ v.reshape(-1).numpy()
            scale = np.abs(ref).max() + np.abs(got).max() + 1e-300
            if np.abs(got - ref).max() > max(1e-7, 1e4 * torch.finfo(q.dtype).eps) * scale:
                self._build(dense=True)
                return self.assemble(q, check=False)
            self.checked = True  # the pattern is the lattice's, not the state's: once is enough
        return H


def symmetric_factor(A: sp.spmatrix):
    """Factor a symmetric sparse matrix with diagonal pivots (SuperLU in
    symmetric mode), and count its negative eigenvalues from the pivots
    (Sylvester's law of inertia). Returns ``(lu, negatives)``; ``negatives``
    is None when SuperLU had to pivot off the diagonal (inertia unknown), and
    ``lu`` is None when the matrix is singular."""
    from scipy.sparse.linalg import splu

    A = sp.csc_matrix(A)
    try:
        lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    except RuntimeError:  # exactly singular
        return None, None
    d = lu.U.diagonal()
    if not np.all(np.isfinite(d)) or np.any(d == 0):
        return None, None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return lu, None
    return lu, int((d < 0).sum())


class Factor:
    """A factorisation of ``H + mu I`` for a symmetric (N, N) sparse ``H``:
    ``pd`` (positive definite: True/False), ``solve(b)``.

    Dense Cholesky (LAPACK through torch) up to ``dense_limit`` unknowns,
    where it is faster than a sparse factorisation of these matrices (the
    blocks along a filament are dense: the 5 x 15 x 12 bundle's Hessian is
    10% full); SuperLU with diagonal pivots and its inertia above."""

    def __init__(self, H: sp.spmatrix, mu: float = 0.0, *, dense_limit: int = 4000, dense=None):
        N = H.shape[0]
        self.N = N
        if N <= dense_limit:
            A = torch.as_tensor(H.toarray() if dense is None else dense, dtype=torch.float64)
            if mu:
                A = A + mu * torch.eye(N, dtype=torch.float64)
            L, info = torch.linalg.cholesky_ex(A)
            self.pd = int(info) == 0
            self._L = L if self.pd else None
            self.kind = "dense Cholesky"
        else:
            lu, neg = symmetric_factor(H + mu * sp.identity(N, format="csr") if mu else H)
            self.pd = lu is not None and neg == 0
            self._lu = lu if self.pd else None
            self._L = None
            self.kind = "sparse LDL (SuperLU, diagonal pivots)"

    def solve(self, b: np.ndarray) -> np.ndarray:
        if not self.pd:
            raise ValueError("the matrix is not positive definite")
        if self._L is not None:
            x = torch.cholesky_solve(torch.as_tensor(b, dtype=torch.float64).reshape(-1, 1), self._L)
            return x.reshape(-1).numpy()
        return self._lu.solve(b)
