"""Sheath containment: interior filaments stay inside the boundary (beyond the
thesis; thesis 6.1 "A quick note on the boundary", 6.3.2; docs/containment.md).

In the thesis's model nothing stops an interior filament from slipping
through the gap between two stiff boundary filaments, which "can't happen in
real life". This term closes the sheath: at every node layer ``k`` the
boundary filaments' nodes, in angular order, are the vertices of a polygon,
and an interior node beyond that polygon pays a quadratic penalty.
"""
from __future__ import annotations

import torch

from ..geometry import Geometry, safe_norm
from .base import EnergyTerm


def cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """z-component of the 2D cross product ``a × b`` over the last dimension (2)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def boundary_cycle(lattice) -> torch.Tensor:
    """Boundary filament indices (B,) in counter-clockwise order about the
    centroid of their base points: the vertices of the sheath polygon."""
    b = torch.nonzero(lattice.boundary).flatten()
    rel = lattice.base[b, 1:] - lattice.base[b, 1:].mean(0)
    return b[torch.argsort(torch.atan2(rel[:, 1], rel[:, 0]))]


def polygon_excess(v: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """How far points lie beyond a polygon, along the ray from its centre.

    Args:
        v: (..., I, 2) points relative to the centre ``c``.
        a: (..., B, 2) polygon vertices relative to ``c``, counter-clockwise.

    Returns:
        (..., I): ``|v| - ρ_b(v)``, where ``ρ_b`` is the distance from ``c``
        to the polygon along the direction of ``v``; positive outside. The
        edge is the one whose wedge ``(a_j, a_{j+1})`` holds ``v``; a point in
        at the centre, or in no wedge (a polygon folded so that it is no
        longer star-shaped about its centre), is measured against the nearest
        vertex's distance instead: ``|v| - min_j |a_j|``.
    """
    b = torch.roll(a, -1, dims=-2)
    A, Bv, V = a[..., None, :, :], b[..., None, :, :], v[..., :, None, :]  # (..., 1, B, 2), (..., I, 1, 2)
    with torch.no_grad():
        inside_wedge = (cross2(A, V) >= 0) & (cross2(V, Bv) > 0)  # (..., I, B)
        found = inside_wedge.any(-1)
        j = inside_wedge.to(torch.int8).argmax(-1, keepdim=True)  # first wedge holding v
    idx = j.unsqueeze(-1).expand(*j.shape, 2)
    a_j = torch.gather(a[..., None, :, :].expand(*v.shape[:-1], *a.shape[-2:]), -2, idx).squeeze(-2)
    b_j = torch.gather(b[..., None, :, :].expand(*v.shape[:-1], *a.shape[-2:]), -2, idx).squeeze(-2)
    rho = safe_norm(v)
    # Ray c + t v/|v| meets the edge a_j + s (b_j - a_j) at t = |v| (a_j × b_j) / (v × (b_j - a_j)).
    denom = cross2(v, b_j - a_j)
    ok = found & (denom > 0)
    safe = torch.where(ok, denom, torch.ones_like(denom))
    t = rho * cross2(a_j, b_j) / safe
    fallback = rho - safe_norm(a).min(-1, keepdim=True).values
    return torch.where(ok, rho - t, fallback)


class Containment(EnergyTerm):
    """Keeps interior nodes inside the sheath polygon of each node layer.

    ``E = c Σ_{f interior} Σ_{k=1..n} max(0, ρ[f,k] - ρ_b,k(α[f,k]) + margin)²``

    At layer ``k`` the polygon's vertices are the boundary filaments' nodes
    ``x[b,k]`` (y, z), in counter-clockwise order about the boundary's base
    centroid (ring ``l`` of the axisymmetric lattice, the four faces of the
    Cartesian one, the hull of a triangulated one: the lattice's
    ``boundary`` mask decides, not its type). ``c_k`` is the centroid of
    those vertices, so the sheath may move sideways; ``ρ[f,k] = |x[f,k] - c_k|``
    and ``ρ_b,k(α)`` is the distance from ``c_k`` to the polygon along the
    node's direction ``α`` (the straight edge between the two boundary nodes
    that bracket ``α``). The penalty is zero for every node at least
    ``margin`` inside the polygon, so the term is zero and stationary at the
    reference state; it is C¹ in the excess ``ρ - ρ_b`` (a quadratic
    barrier that starts with zero slope). ``ρ_b`` itself has corners at the
    boundary nodes' directions, so the energy is C¹ except on those rays
    while a node is in contact, a set of measure zero (docs/containment.md).

    Args:
        c: penalty stiffness (energy / length²), ≥ 0, scalar or (S,).
        margin: keep interior nodes this far (along the ray) inside the
            polygon, ≥ 0 (default 0). Must leave the reference state inside.
    """

    name = "containment"

    def __init__(self, c=1.0, margin: float = 0.0):
        super().__init__()
        self.coefficient("c", c, nonnegative=True, label="c")
        if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not margin >= 0 \
                or margin == float("inf"):
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        self.margin = float(margin)

    def is_zero(self) -> bool:
        return bool((self.c == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        if int(lattice.boundary.sum()) < 3:
            raise ValueError(f"Containment needs a boundary of at least 3 filaments to enclose the others; "
                             f"this {lattice.kind} lattice has {int(lattice.boundary.sum())}")
        self.register_buffer("ring", boundary_cycle(lattice))
        self.register_buffer("interior", torch.nonzero(~lattice.boundary).flatten())
        if self.interior.numel():
            yz = lattice.base[:, 1:]
            a = yz[self.ring]
            c = a.mean(0)
            ex = polygon_excess(yz[self.interior] - c, a - c) + self.margin
            if bool((ex > 0).any()):
                raise ValueError(f"Containment: in the reference state some interior filament is not inside the "
                                 f"boundary polygon by more than margin={self.margin:g} (largest excess "
                                 f"{ex.max().item():.3g}); reduce margin")

    def excess(self, geom: Geometry) -> torch.Tensor:
        """``ρ - ρ_b`` of every interior node, (..., I, n) for layers k = 1..n; > 0 outside."""
        x = geom.x[..., 1:, 1:].transpose(-3, -2)  # (..., n, F, 2), layer-major
        a = x[..., self.ring, :]
        c = a.mean(-2, keepdim=True)
        ex = polygon_excess(x[..., self.interior, :] - c, a - c)  # (..., n, I)
        return ex.transpose(-1, -2)

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.interior.numel() == 0:
            return geom.q.new_zeros(geom.batch_shape)
        over = torch.relu(self.excess(geom) + self.margin)
        return self.c * (over ** 2).sum((-1, -2))
