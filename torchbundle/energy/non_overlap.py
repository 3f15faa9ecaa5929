"""The tetrahedral-volume penalty that keeps filaments from crossing (MODEL.md §3, thesis 5.3)."""
from __future__ import annotations

import torch

from ..geometry import Geometry
from .base import EnergyTerm, per_scene

# Corner tetrahedra of a quad cell's hexahedron between layers k-1 and k, as
# (cell column, layer) for the corner o and the ends of e1, e2, e3; columns
# 0..3 are a, b, c, d and layer 1 is k, 0 is k-1 (MODEL.md §3, T1-T4).
QUAD_TETS = (
    ((0, 1), (0, 0), (1, 1), (2, 1)),  # T1: o = a_k
    ((1, 0), (1, 1), (0, 0), (3, 0)),  # T2: o = b_{k-1}
    ((2, 0), (2, 1), (3, 0), (0, 0)),  # T3: o = c_{k-1}
    ((3, 1), (3, 0), (2, 1), (1, 1)),  # T4: o = d_k
)
# A triangular cell's prism, cut into 3 tetrahedra (P1-P3).
PRISM_TETS = (
    ((0, 0), (1, 0), (2, 0), (0, 1)),  # P1: o = a_{k-1}
    ((1, 0), (2, 0), (0, 1), (1, 1)),  # P2: o = b_{k-1}
    ((2, 0), (0, 1), (1, 1), (2, 1)),  # P3: o = c_{k-1}
)


def tetrahedron_layout(cells: torch.Tensor, n: int) -> torch.Tensor:
    """Flat node indices (T, 4) of (o, o+e1, o+e2, o+e3) for every tetrahedron,
    ordered (cell, slice k = 1..n, corner)."""
    tets = QUAD_TETS if cells.shape[1] == 4 else PRISM_TETS
    N = n + 1
    k = torch.arange(1, n + 1, device=cells.device)  # slice k joins layers k-1 and k
    corners = []
    for tet in tets:
        pts = [cells[:, col:col + 1] * N + (k - 1 + layer) for col, layer in tet]  # each (C, n)
        corners.append(torch.stack(pts, dim=-1))  # (C, n, 4)
    return torch.stack(corners, dim=2).reshape(-1, 4)


def signed_volumes(x_flat: torch.Tensor, layout: torch.Tensor) -> torch.Tensor:
    """``w = e1·(e2×e3)/6`` per tetrahedron, (..., T)."""
    p = x_flat[..., layout, :]  # (..., T, 4, 3)
    e = p[..., 1:, :] - p[..., :1, :]
    return (e[..., 0, :] * torch.linalg.cross(e[..., 1, :], e[..., 2, :])).sum(-1) / 6.0


def corner_volumes(x_before: torch.Tensor, x_after: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """``w = e1·(e2×e3)/6`` of every tetrahedron, (..., C, n, T_cell), from the
    nodes ``k-1`` and ``k`` of slices ``k = 1..n`` (each (..., F, n, 3), see
    :attr:`Geometry.x_before`): the same values, in the same (cell, slice,
    corner) order, as :func:`signed_volumes` over :func:`tetrahedron_layout`.

    The cells' columns are gathered as whole filaments (rows of (n, 3)) and
    unbound, so the backward is one row-wise index_add per layer instead of
    a scatter of 3-vectors per node and a zero-filled copy per slice.
    """
    tets = QUAD_TETS if cells.shape[1] == 4 else PRISM_TETS
    ncol, C = cells.shape[1], cells.shape[0]
    idx = cells.t().reshape(-1)
    layers = [x.index_select(x.ndim - 3, idx).unflatten(-3, (ncol, C)).unbind(-4) for x in (x_before, x_after)]
    ws = []
    for o, p1, p2, p3 in tets:
        xo = layers[o[1]][o[0]]
        e1, e2, e3 = (layers[p[1]][p[0]] - xo for p in (p1, p2, p3))
        ws.append((e1 * torch.linalg.cross(e2, e3, dim=-1)).sum(-1))
    return torch.stack(ws, dim=-1) / 6.0


def penalty(u: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
    """``h(u) = exp(-C2 u)`` for ``u ≥ -1``, continued linearly below:
    ``exp(C2)(1 - C2(u + 1))``, so energy and gradient stay finite.

    Each branch sees only its own ``u`` (the double-where trick): where
    ``exp(C2)`` overflows (``C2 > 88`` in float32, ``> 709`` in float64) the
    unused branch would otherwise put ``0 * inf = NaN`` into the gradient of
    every tetrahedron, even at the reference state."""
    low = u < -1
    minus_one = -torch.ones_like(u)
    u_hi = torch.where(low, minus_one, u)
    u_lo = torch.where(low, u, minus_one)
    return torch.where(low, torch.exp(c2) * (1 - c2 * (u_lo + 1)), torch.exp(-c2 * u_hi))


class NonOverlap(EnergyTerm):
    """``E_t = Σ C1 h(V/V0)`` over the corner tetrahedra of every cell and slice.

    ``V0 = |w_ref|``. With ``signed`` (default) ``V = w·sign(w_ref)``, negative
    once a tetrahedron inverts; ``signed=False`` uses ``|w|`` as the thesis does.
    """

    name = "non_overlap"

    def __init__(self, c1=1e-3, c2=1.0, signed: bool = True):
        super().__init__()
        self.coefficient("c1", c1, nonnegative=True, label="c1")
        self.coefficient("c2", c2, nonnegative=True, label="c2")
        if not isinstance(signed, bool):
            raise TypeError(f"signed must be True or False, got {signed!r}")
        self.signed = signed

    def is_zero(self) -> bool:
        return bool((self.c1 == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        layout = tetrahedron_layout(lattice.cells, lattice.n)
        w0 = signed_volumes(lattice.reference_positions().reshape(-1, 3), layout)
        if w0.numel() and bool((w0.abs() <= 1e-14 * lattice.r ** 3).any()):
            raise ValueError("NonOverlap: the lattice has a cell with a degenerate (zero-volume) tetrahedron")
        self.register_buffer("layout", layout)
        self.register_buffer("v0", w0.abs())
        self.register_buffer("sign0", torch.sign(w0))
        self.register_buffer("scale", torch.sign(w0) / w0.abs())  # u = w * sign0 / v0 in one multiply

    def reduced_volumes(self, geom: Geometry) -> torch.Tensor:
        """``u = V / V0`` per tetrahedron, (..., T), ordered (cell, slice, corner)."""
        w = corner_volumes(geom.x_before, geom.x_after, geom.lattice.cells).flatten(-3)
        return w * self.scale if self.signed else w.abs() / self.v0

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.layout.shape[0] == 0:
            return geom.q.new_zeros(geom.batch_shape)
        u = self.reduced_volumes(geom)
        return self.c1 * penalty(u, per_scene(self.c2, 1)).sum(-1)
