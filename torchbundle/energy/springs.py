"""Straight and diagonal springs between neighbouring filaments (docs/model.md §3, thesis 5.2)."""
from __future__ import annotations

import torch

from ..geometry import Geometry
from .base import EnergyTerm


def spring_layout(pairs: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat node indices ``f*(n+1)+k`` of every spring's two ends.

    Returns (straight, diagonal), each (S, 2). Straight springs at ``k = 0``
    join two fixed nodes, so they are constant and left out.
    """
    a, b = pairs[:, 0:1], pairs[:, 1:2]
    N = n + 1
    k = torch.arange(n + 1, device=pairs.device)
    straight = torch.stack((a * N + k[1:], b * N + k[1:]), dim=-1).reshape(-1, 2)
    up = torch.stack((a * N + k[:-1], b * N + k[1:]), dim=-1).reshape(-1, 2)     # |x[b,k+1] - x[a,k]|
    down = torch.stack((a * N + k[1:], b * N + k[:-1]), dim=-1).reshape(-1, 2)   # |x[b,k-1] - x[a,k]|
    return straight, torch.cat((up, down), dim=0)


def spring_strain_sq(x_flat: torch.Tensor, ends: torch.Tensor, d0: torch.Tensor) -> torch.Tensor:
    """``((d - d0)/d0)²`` per spring, (..., S), from nodes (..., F*(n+1), 3)."""
    d = torch.linalg.vector_norm(x_flat[..., ends[:, 1], :] - x_flat[..., ends[:, 0], :], dim=-1)
    return ((d - d0) / d0) ** 2


def _ends(xc: torch.Tensor, pairs_ab: torch.Tensor, P: int):
    """Filaments a and b of every pair, each (..., 3, P, n), from component-first nodes (..., 3, F, n)."""
    return xc.index_select(xc.ndim - 2, pairs_ab.reshape(-1)).unflatten(-2, (2, P)).unbind(-3)


def _strain_sq(v: torch.Tensor, d0: torch.Tensor) -> torch.Tensor:
    """``Σ ((|v| - d0)/d0)²`` over the pairs and slices, (...), for component-first v (..., 3, P, n).

    ``|v| = sqrt(Σ v² + tiny)`` (``tiny`` the dtype's smallest normal
    number): the same value wherever ``|v|² > 1e-284`` (float64), and a
    zero, not NaN, gradient where two nodes coincide. (``linalg.vector_norm``
    over the component dimension took 9x longer, eager.)"""
    d = _length(v, -3)
    return (((d - d0) / d0) ** 2).sum((-1, -2))


def _length(v: torch.Tensor, dim: int) -> torch.Tensor:
    """``sqrt(Σ v² + tiny)`` over ``dim``: the one formula for spring lengths
    and their rest lengths, so the reference state has zero strain exactly."""
    return torch.sqrt((v * v).sum(dim) + torch.finfo(v.dtype).tiny)


class Springs(EnergyTerm):
    """``Σ g(d, d0)``, ``g = (K/2)((d - d0)/d0)²``, over straight springs
    ``|x[b,k] - x[a,k]|`` and diagonal springs ``|x[b,k±1] - x[a,k]|``
    (stiffness ``k_diag``, default ``k``) for every lattice pair ``(a, b)``.
    ``d0`` is the same distance in the reference state."""

    name = "springs"

    def __init__(self, k=1e-4, k_diag=None):
        super().__init__()
        self.coefficient("k", k, nonnegative=True, label="k")
        self.coefficient("k_diag", k if k_diag is None else k_diag, nonnegative=True, label="k_diag")

    def is_zero(self) -> bool:
        return bool((self.k == 0).all() and (self.k_diag == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        straight, diagonal = spring_layout(lattice.pairs, lattice.n)
        x0 = lattice.reference_positions().reshape(-1, 3)
        self.register_buffer("pairs_ab", lattice.pairs.t().contiguous())  # (2, P): ends a and b
        self.register_buffer("straight", straight)
        self.register_buffer("diagonal", diagonal)
        self.register_buffer("d0_straight", _length(x0[straight[:, 1]] - x0[straight[:, 0]], -1))
        self.register_buffer("d0_diagonal", _length(x0[diagonal[:, 1]] - x0[diagonal[:, 0]], -1))

    def energy(self, geom: Geometry) -> torch.Tensor:
        # Whole filaments are gathered (rows of n, per component) for both ends
        # of every pair, from nodes k-1 and k of each slice; the three spring
        # families are differences of these. Same formula as spring_strain_sq
        # over the flat layouts, but a row gather and its index_add backward
        # are far cheaper than gathering and scattering 3-vectors node by node.
        P = self.pairs_ab.shape[1]
        a0, b0 = _ends(geom.xc_before, self.pairs_ab, P)  # nodes k-1, k = 1..n
        a1, b1 = _ends(geom.xc, self.pairs_ab, P)         # nodes k
        n = a1.shape[-1]
        d0s = self.d0_straight.reshape(P, n)
        d0d = self.d0_diagonal.reshape(2, P, n)
        e_s = _strain_sq(b1 - a1, d0s)
        e_up = _strain_sq(b1 - a0, d0d[0])     # |x[b,k+1] - x[a,k]|
        e_down = _strain_sq(b0 - a1, d0d[1])   # |x[b,k-1] - x[a,k]|
        return 0.5 * (self.k * e_s + self.k_diag * (e_up + e_down))
