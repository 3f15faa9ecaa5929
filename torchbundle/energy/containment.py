"""Sheath containment: interior filaments stay inside the boundary (beyond the
thesis; thesis 6.1 "A quick note on the boundary", 6.3.2; docs/containment.md).

In the thesis's model nothing stops an interior filament from slipping
through the gap between two stiff boundary filaments, which "can't happen in
real life". This term closes the sheath: at every node layer ``k`` a smooth
closed curve passes through the boundary filaments' nodes, in angular order,
and an interior node beyond it pays a quadratic penalty.
"""
from __future__ import annotations

import torch

from ..geometry import Geometry, safe_norm
from .._checks import check_nonnegative
from ..defaults import CONTAINMENT_C, CONTAINMENT_MARGIN
from .base import EnergyTerm, node_weights, zero_energy


def cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """z-component of the 2D cross product ``a × b`` over the last dimension (2)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def boundary_cycle(lattice) -> torch.Tensor:
    """Boundary filament indices (B,) in counter-clockwise order about the
    centroid of their base points: the vertices of the sheath."""
    b = torch.nonzero(lattice.boundary).flatten()
    rel = lattice.base[b, 1:] - lattice.base[b, 1:].mean(0)
    return b[torch.argsort(torch.atan2(rel[:, 1], rel[:, 0]))]


def _angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Signed angle from ``a`` to ``b`` (..., 2) -> (...), in (-π, π]."""
    return torch.atan2(cross2(a, b), (a * b).sum(-1))


def sheath_radius(v: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The sheath's distance from its centre in the direction of each point.

    The sheath is the closed curve ``ρ_b(α)`` through the vertices ``a``: on
    the wedge between consecutive vertices ``a_j``, ``a_{j+1}`` (angles
    ``β_j``, gap ``h_j = β_{j+1} - β_j``, radii ``R_j = |a_j|``) it is the
    cubic Hermite interpolant in angle, ``τ = (α - β_j)/h_j``,

        ρ_b = H00(τ) R_j + H10(τ) h_j m_j + H01(τ) R_{j+1} + H11(τ) h_j m_{j+1},

    with Catmull–Rom slopes ``m_j = (R_{j+1} - R_{j-1}) / (h_{j-1} + h_j)``, so
    ``ρ_b`` passes through every vertex and is C¹ in ``α`` and in the
    vertices: the smooth version of linear interpolation in angle between
    the two boundary filaments that bracket the point. For a regular ring it
    is the circle through the ring.

    Args:
        v: (..., I, 2) points relative to the centre.
        a: (..., B, 2) vertices relative to the centre, counter-clockwise.

    Returns:
        ``(rho_b, found)``, each (..., I): ``found`` is False for a point at
        the centre or in no wedge (a sheath folded so that it is no longer
        star-shaped about its centre); ``rho_b`` is then the smallest ``R_j``.
    """
    nxt = torch.roll(a, -1, dims=-2)
    R = safe_norm(a)                                     # (..., B)
    h = _angle(a, nxt)                                   # (..., B): gap to the next vertex
    R_next, R_prev = torch.roll(R, -1, dims=-1), torch.roll(R, 1, dims=-1)
    m = (R_next - R_prev) / (h + torch.roll(h, 1, dims=-1))
    A, N, V = a[..., None, :, :], nxt[..., None, :, :], v[..., :, None, :]
    with torch.no_grad():
        wedge = (cross2(A, V) >= 0) & (cross2(V, N) > 0) & (h[..., None, :] > 0)  # (..., I, B)
        found = wedge.any(-1) & (safe_norm(v) > 0)
        j = wedge.to(torch.int8).argmax(-1, keepdim=True)  # the first wedge holding the point

    def pick(t):  # (..., B) -> (..., I), the value of each point's wedge
        return torch.gather(t[..., None, :].expand(*v.shape[:-1], t.shape[-1]), -1, j).squeeze(-1)

    idx2 = j.unsqueeze(-1).expand(*j.shape, 2)
    a_j = torch.gather(a[..., None, :, :].expand(*v.shape[:-1], *a.shape[-2:]), -2, idx2).squeeze(-2)
    # Points with no wedge get a harmless stand-in, so no NaN reaches the gradient (double where).
    v_safe = torch.where(found[..., None], v, a_j)
    hj = pick(h)
    tau = _angle(a_j, v_safe) / hj
    t2, t3 = tau * tau, tau * tau * tau
    rho_b = ((2 * t3 - 3 * t2 + 1) * pick(R) + (t3 - 2 * t2 + tau) * hj * pick(m)
             + (3 * t2 - 2 * t3) * pick(R_next) + (t3 - t2) * hj * pick(torch.roll(m, -1, dims=-1)))
    return torch.where(found, rho_b, R.min(-1, keepdim=True).values.expand_as(rho_b)), found


def sheath_excess(v: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """``|v| - ρ_b(v)`` (..., I) for points ``v`` (..., I, 2) and sheath vertices
    ``a`` (..., B, 2), both relative to the centre; positive outside
    (:func:`sheath_radius`)."""
    rho_b, _ = sheath_radius(v, a)
    return safe_norm(v) - rho_b


class Containment(EnergyTerm):
    """Keeps interior nodes inside the sheath of each node layer (docs/containment.md).

    ``E = c Σ_{f interior} Σ_{k=1..n} w_k max(0, ρ[f,k] - ρ_b,k(α[f,k]) + margin)²``

    ``w_k``: the node weights of the model's ``scaling``
    (:func:`~torchbundle.energy.base.node_weights`): the trapezoid ``r, ..., r,
    r/2`` for ``"per_length"`` (``c`` per unit length), 1 for ``"thesis"``.

    At layer ``k`` the sheath passes through the boundary filaments' nodes
    ``x[b,k]`` (y, z), taken in counter-clockwise order about the boundary's
    base centroid (ring ``l`` of the axisymmetric lattice, the four faces of
    the Cartesian one, the hull of a triangulated one: the lattice's
    ``boundary`` mask decides, not its type). ``c_k``, the centroid of those
    nodes, is the sheath's centre, so the sheath may move sideways;
    ``ρ[f,k] = |x[f,k] - c_k|``, ``α`` the node's angle about ``c_k``, and
    ``ρ_b,k(α)`` the sheath's radius in that direction: the cubic Hermite
    interpolant in angle of the radii of the two boundary nodes bracketing
    ``α``, with Catmull–Rom slopes (:func:`sheath_radius`). For a round
    sheath that is the circle through its filaments; along a straight face
    it passes through every face filament and stays close to the face
    between them (within 1% on the tested Cartesian face).

    Smoothness: ``ρ_b`` is C¹ in ``α`` and in every node, and the penalty
    ``max(0, ·)²`` is C¹ (zero slope at contact), so the energy is C¹; it is
    zero, with zero gradient, while every interior node is at least
    ``margin`` inside (the reference state, checked when the term is bound).
    A quadratic penalty lets a pushed node sink in by about force/(2c);
    ``margin`` keeps that inside the sheath. Energy name ``"containment"``,
    shape ``(...)``.

    Args:
        c: penalty stiffness (energy / length²), ≥ 0, scalar or (S,);
            default 100 (``torchbundle.defaults.CONTAINMENT_C``, the term
            catalogue's: docs/containment.md).
        margin: keep interior nodes this far (along the ray) inside the
            sheath, ≥ 0 (default 0.05, ``CONTAINMENT_MARGIN``). Must leave
            the reference state inside.
    """

    name = "containment"

    def __init__(self, c=CONTAINMENT_C, margin: float = CONTAINMENT_MARGIN):
        super().__init__()
        self.coefficient("c", c, nonnegative=True, label="c")
        self.margin = check_nonnegative("margin", margin)

    def is_zero(self) -> bool:
        return bool((self.c == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        if int(lattice.boundary.sum()) < 3:
            raise ValueError(f"Containment needs a boundary of at least 3 filaments to enclose the others; "
                             f"this {lattice.kind} lattice has {int(lattice.boundary.sum())}")
        self.register_buffer("ring", boundary_cycle(lattice))
        self.register_buffer("weights", node_weights(lattice, self.scaling))
        self.register_buffer("interior", torch.nonzero(~lattice.boundary).flatten())
        if self.interior.numel():
            yz = lattice.base[:, 1:]
            a = yz[self.ring]
            c = a.mean(0)
            ex = sheath_excess(yz[self.interior] - c, a - c) + self.margin
            if bool((ex > 0).any()):
                raise ValueError(f"Containment: in the reference state some interior filament is not inside the "
                                 f"sheath by more than margin={self.margin:g} (largest excess "
                                 f"{ex.max().item():.3g}); reduce margin")

    def excess(self, geom: Geometry) -> torch.Tensor:
        """``ρ - ρ_b`` of every interior node, (..., I, n) for layers k = 1..n; > 0 outside the sheath."""
        x = geom.x_after[..., 1:].transpose(-3, -2)  # (..., n, F, 2), layer-major
        a = x[..., self.ring, :]
        c = a.mean(-2, keepdim=True)
        ex = sheath_excess(x[..., self.interior, :] - c, a - c)  # (..., n, I)
        return ex.transpose(-1, -2)

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.interior.numel() == 0:
            return zero_energy(geom)
        over = torch.relu(self.excess(geom) + self.margin)
        return self.c * (over ** 2 * self.weights).sum((-1, -2))
