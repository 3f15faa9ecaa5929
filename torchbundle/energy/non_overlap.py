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


def penalty(u: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
    """``h(u) = exp(-C2 u)`` for ``u ≥ -1``, continued linearly below:
    ``exp(C2)(1 - C2(u + 1))``, so energy and gradient stay finite."""
    low = u < -1
    u_hi = torch.where(low, -torch.ones_like(u), u)
    exp_part = torch.exp(-c2 * u_hi)
    return torch.where(low, torch.exp(c2) * (1 - c2 * (u + 1)), exp_part)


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

    def reduced_volumes(self, geom: Geometry) -> torch.Tensor:
        """``u = V / V0`` per tetrahedron, (..., T)."""
        w = signed_volumes(geom.x.flatten(-3, -2), self.layout)
        v = w * self.sign0 if self.signed else w.abs()
        return v / self.v0

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.layout.shape[0] == 0:
            return geom.q.new_zeros(geom.batch_shape)
        u = self.reduced_volumes(geom)
        return self.c1 * penalty(u, per_scene(self.c2, 1)).sum(-1)
