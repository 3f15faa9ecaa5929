"""The coupling between neighbouring filaments (docs/model.md §3, thesis 5.2).

Two forms, chosen by the model's ``scaling`` (docs/model-physics.md §2):

* ``"per_length"`` (default), the continuum coupling: each lattice pair
  ``(a, b)`` is a link with a stretch and a shear stiffness per unit length of
  filament, evaluated at the edge midpoints and summed with the midpoint
  rule, so its energy converges (O(1/n²)) as ``n`` grows at fixed ``k``,
  ``k_diag``;
* ``"thesis"``: the thesis's straight springs at every node layer and
  diagonal springs ``|x[b,k±1] - x[a,k]|``, whose shear stiffness depends on
  ``r/d`` and so on ``n``.
"""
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
    over the component dimension is slower, eager: experiments/benchmarks/README.md,
    section 1.)"""
    d = _length(v, -3)
    return (((d - d0) / d0) ** 2).sum((-1, -2))


def _length(v: torch.Tensor, dim: int) -> torch.Tensor:
    """``sqrt(Σ v² + tiny)`` over ``dim``: the one formula for spring lengths
    and their rest lengths, so the reference state has zero strain exactly."""
    return torch.sqrt((v * v).sum(dim) + torch.finfo(v.dtype).tiny)


class Springs(EnergyTerm):
    """The coupling of every lattice pair ``(a, b)``; stiffnesses ``k`` and
    ``k_diag`` (default ``k``). ``k`` has no default: its calibrated value
    depends on the form, 0.15 per unit length (with ``k_diag = 0.03``,
    ``torchbundle.defaults.PER_LENGTH``) and 0.07 per node
    (``THESIS_PER_NODE``; docs/model.md §7).

    ``scaling="per_length"`` (the model's default): with ``m_k = x[k-1] +
    (r/2) t_k`` the midpoint of edge ``k``, ``Δ_k = m[b,k] - m[a,k]``,
    ``τ_k = (t[a,k] + t[b,k]) / |t[a,k] + t[b,k]|`` the pair's mean tangent and
    ``d0 = |base[b] - base[a]|``,

        ``δ_k = Δ_k·τ_k`` (the axial slide of b relative to a),
        ``ε_k = |Δ_k - δ_k τ_k| / d0 - 1`` (transverse stretch of the link),
        ``γ_k = δ_k / d0`` (its shear),
        ``E = Σ_pairs Σ_{k=1..n} r [(k/2) ε_k² + (k_diag/2) γ_k²]``:

    ``k`` is the link's stretch stiffness and ``k_diag`` its shear stiffness,
    both per unit length of filament; ``E -> Σ_pairs ∫ ((k/2) ε² + (k_diag/2)
    γ²) ds`` as ``n -> ∞``.

    ``scaling="thesis"``: ``Σ g(d, d0)``, ``g = (K/2)((d - d0)/d0)²``, over
    straight springs ``|x[b,k] - x[a,k]|`` (``K = k``) and diagonal springs
    ``|x[b,k±1] - x[a,k]|`` (``K = k_diag``), ``d0`` the same distance in the
    reference state. Their small-strain equivalent in the per-length form
    is :func:`thesis_equivalent` (docs/model-physics.md §2).
    """

    name = "springs"

    def __init__(self, k, k_diag=None):
        super().__init__()
        self.coefficient("k", k, nonnegative=True, label="k")
        self.coefficient("k_diag", k if k_diag is None else k_diag, nonnegative=True, label="k_diag")

    def is_zero(self) -> bool:
        return bool((self.k == 0).all() and (self.k_diag == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        self.register_buffer("pairs_ab", lattice.pairs.t().contiguous())  # (2, P): ends a and b
        if self.scaling == "per_length":
            base = lattice.base
            d0_vec = base[lattice.pairs[:, 1]] - base[lattice.pairs[:, 0]]  # (P, 3), x-component 0
            self.register_buffer("d0_vec", d0_vec.t().contiguous())       # (3, P)
            self.register_buffer("d0_link", _length(d0_vec, -1))
            self.register_buffer("edge", torch.tensor(lattice.r, dtype=torch.float64))
            return
        straight, diagonal = spring_layout(lattice.pairs, lattice.n)
        x0 = lattice.reference_positions().reshape(-1, 3)
        self.register_buffer("straight", straight)
        self.register_buffer("diagonal", diagonal)
        self.register_buffer("d0_straight", _length(x0[straight[:, 1]] - x0[straight[:, 0]], -1))
        self.register_buffer("d0_diagonal", _length(x0[diagonal[:, 1]] - x0[diagonal[:, 0]], -1))

    def link_strains(self, geom: Geometry) -> tuple[torch.Tensor, torch.Tensor]:
        """``(ε, γ)`` of the per-length form, each (..., P, n): the transverse
        stretch and the shear of every pair's link at every edge midpoint."""
        if self.scaling != "per_length":
            raise ValueError("Springs.link_strains is the per_length coupling; this model has scaling='thesis'")
        P = self.pairs_ab.shape[1]
        ta, tb = _ends(geom.tc, self.pairs_ab, P)
        ca, cb = _ends(geom.tcum, self.pairs_ab, P)
        # Δ_k = m[b,k] - m[a,k] = D0 + r (Σ_{s<=k} (t_b - t_a)_s - (t_b - t_a)_k / 2), from the
        # cumulative tangent sums rather than the nodes: exactly D0 at q = 0 (zero strain, not
        # rounding), no cancellation against the bases of close neighbours, and each slice reads
        # only its own sums (so the Hessian in geom's arrays stays banded, solvers/operators.py)
        dt = tb - ta
        delta = self.d0_vec[..., None] + self.edge * ((cb - ca) - 0.5 * dt)
        # δ = Δ·τ with τ = (t_a + t_b)/2, |τ| = cos(α/2) <= 1 for tangents at an angle α: smooth even
        # where the neighbours' tangents are opposite (a normalised mean tangent is undefined there),
        # and |Δ|² - δ² >= 0 (Cauchy-Schwarz)
        slide = 0.5 * (delta * (ta + tb)).sum(-3)
        perp_sq = torch.clamp_min((delta * delta).sum(-3) - slide * slide, 0.0)
        d0 = self.d0_link[:, None]
        eps = torch.sqrt(perp_sq + torch.finfo(perp_sq.dtype).tiny) / d0 - 1
        return eps, slide / d0

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.scaling == "per_length":
            eps, gamma = self.link_strains(geom)
            return (0.5 * self.edge) * (self.k * (eps * eps).sum((-1, -2))
                                        + self.k_diag * (gamma * gamma).sum((-1, -2)))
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


def thesis_equivalent(k, k_diag, d0: float, r: float) -> tuple[float, float]:
    """Per-length ``(k, k_diag)`` of the continuum coupling with the same
    small-strain energy as the thesis's springs ``(K, K_diag)`` (per node) on
    a pair at spacing ``d0`` and edge length ``r`` (docs/model-physics.md §2):

        ``k_len = (K + 2 K_diag d0⁴/(d0² + r²)²) / r``,
        ``k_diag_len = 2 K_diag r d0² / (d0² + r²)²``.

    The thesis's shear stiffness is ``∝ r²/(d0² + r²)²``: it depends on ``n``
    (and on each pair's ``d0``), which is why that form has no continuum limit.
    """
    k, k_diag, d0, r = float(k), float(k_diag), float(d0), float(r)
    if not d0 > 0 or not r > 0:
        raise ValueError(f"d0 and r must be > 0, got d0={d0}, r={r}")
    den = (d0 * d0 + r * r) ** 2
    return (k + 2 * k_diag * d0 ** 4 / den) / r, 2 * k_diag * r * d0 * d0 / den
