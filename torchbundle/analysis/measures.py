"""Measures of a deformed bundle, computed from node positions.

Every function takes nodes ``x`` of shape (..., F, n+1, 3) (``Model.positions(q)``)
and the :class:`~torchbundle.Lattice`, and works on a batch of scenes. Notation:
``L`` the filament length, ``base[f]`` node 0, ``a = lattice.axis`` the (y, z) of
the bundle axis, ``p[f,k] = x[f,k]_{yz} - a`` the cross-section position,
``p0[f] = base[f]_{yz} - a`` its reference, ``ρ = |p|``, ``ρ0 = |p0|``,
``d[f,k] = p[f,k] - p0[f]`` the lateral deflection, and the unit vectors of the
base point ``ê_r = p0/ρ0`` (radial) and ``ê_t = (-ê_r,z, ê_r,y)``
(tangential, counter-clockwise about +x). A filament on the axis (``ρ0 = 0``)
has ``ê_r = ê_t = 0``: its deflection has no radial or tangential part.
"""
from __future__ import annotations

import numpy as np
import torch

from ..lattice import Lattice


def _check(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    if not isinstance(lattice, Lattice):
        raise TypeError(f"lattice must be a torchbundle Lattice, got {type(lattice).__name__}")
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"x must be a torch.Tensor of node positions (..., F, n+1, 3), got {type(x).__name__}")
    shape = (lattice.num_filaments, lattice.n + 1, 3)
    if x.ndim < 3 or tuple(x.shape[-3:]) != shape:
        raise ValueError(f"x must have shape (..., {shape[0]}, {shape[1]}, 3) = (..., F, n+1, 3) for this lattice, "
                         f"got {tuple(x.shape)}")
    return x.to(lattice.base.dtype)


def frame(lattice: Lattice) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(p0, ê_r, ê_t)`` of the base points, each (F, 2); ``ρ0 = |p0|``."""
    p0 = lattice.base[:, 1:] - lattice.axis
    rho0 = torch.linalg.vector_norm(p0, dim=-1, keepdim=True)
    er = torch.where(rho0 > 1e-12, p0 / torch.where(rho0 > 1e-12, rho0, torch.ones_like(rho0)), torch.zeros_like(p0))
    et = torch.stack((-er[:, 1], er[:, 0]), dim=-1)
    return p0, er, et


def reference_radius(lattice: Lattice) -> torch.Tensor:
    """``ρ0[f] = |base[f]_{yz} - a|``, (F,)."""
    return torch.linalg.vector_norm(frame(lattice)[0], dim=-1)


def end_shortening(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """``(L - (x[f,n]_x - base[f]_x)) / L``, (..., F): 0 straight, > 0 shortened.

    The thesis's measure of buckling (6.1): the bundle opposes the axial load
    by shortening its projection on x.
    """
    x = _check(x, lattice)
    L = lattice.length
    return (L - (x[..., :, -1, 0] - lattice.base[:, 0])) / L


def deflection(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """``d[f,k] = x[f,k]_{yz} - base[f]_{yz}``, (..., F, n+1, 2)."""
    x = _check(x, lattice)
    return x[..., 1:] - lattice.base[:, None, 1:]


def max_deflection(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """``max_k |d[f,k]|``, (..., F): the largest lateral (y, z) distance of a node from its base point."""
    return torch.linalg.vector_norm(deflection(x, lattice), dim=-1).amax(-1)


def radial_tangential(x: torch.Tensor, lattice: Lattice) -> tuple[torch.Tensor, torch.Tensor]:
    """``(d·ê_r, d·ê_t)``, each (..., F, n+1): the deflection's radial (outward > 0)
    and tangential (counter-clockwise > 0) parts about the bundle axis."""
    d = deflection(x, lattice)
    _, er, et = frame(lattice)
    return (d * er[:, None, :]).sum(-1), (d * et[:, None, :]).sum(-1)


def buckling_direction(x: torch.Tensor, lattice: Lattice) -> tuple[torch.Tensor, torch.Tensor]:
    """Direction of each filament's largest deflection.

    At ``k* = argmax_k |d[f,k]|``, ``angle = atan2(d·ê_t, d·ê_r)`` in (-π, π]
    (0 radially outward, π/2 counter-clockwise, ±π inward, -π/2 clockwise),
    and a code (..., F) ``+1`` outward, ``-1`` inward (radial part dominant,
    ``|d_r| >= |d_t|``), ``+2`` counter-clockwise, ``-2`` clockwise
    (tangential part dominant), ``0`` for an undeflected or on-axis filament.

    Returns:
        (angle, code), each (..., F).
    """
    d = deflection(x, lattice)
    dr, dt = radial_tangential(x, lattice)
    k = torch.linalg.vector_norm(d, dim=-1).argmax(-1, keepdim=True)
    r_, t_ = dr.gather(-1, k)[..., 0], dt.gather(-1, k)[..., 0]
    angle = torch.atan2(t_, r_)
    radial = r_.abs() >= t_.abs()
    code = torch.where(radial, torch.sign(r_), 2 * torch.sign(t_)).to(torch.int64)
    return angle, code


def mean_radius(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """``ρ̄[f] = (1/(n+1)) Σ_{k=0..n} ρ[f,k]``, the mean radial deformed distance (..., F).

    Compare with :func:`reference_radius` ``ρ0[f]``: node 0 (fixed) and a pinned
    node ``n`` sit at ``ρ0``, so ``ρ̄ > ρ0`` exactly when the free nodes are on
    average further out (thesis 8.2.2).
    """
    x = _check(x, lattice)
    return torch.linalg.vector_norm(x[..., 1:] - lattice.axis, dim=-1).mean(-1)


def pinch_profile(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """Inward displacement of the boundary per node layer, relative, (..., n+1).

    Round lattices (axisymmetric, triangulated): ``1 - mean_{f∈∂} ρ[f,k] / mean_{f∈∂} ρ0[f]``
    over the boundary filaments. Cartesian: the mean over face memberships
    (a corner counts on both of its faces) of the inward displacement
    ``-face_y d_y / (W/2)`` and ``-face_z d_z / (H/2)``. Positive = pinched
    inward, 0 at the fixed layer ``k = 0``.
    """
    x = _check(x, lattice)
    if lattice.kind == "cartesian":
        d = deflection(x, lattice)
        parts, count = [], 0
        for c, face, ext in ((0, lattice.face_y, getattr(lattice, "width", 1.0)),
                             (1, lattice.face_z, getattr(lattice, "height", 1.0))):
            sel = face != 0
            if bool(sel.any()):
                parts.append((-face[sel, None] * d[..., sel, :, c]).sum(-2) / (ext / 2))
                count += int(sel.sum())
        if not parts:
            return x.new_zeros(x.shape[:-3] + (lattice.n + 1,))
        return sum(parts) / count
    b = lattice.boundary
    rho = torch.linalg.vector_norm(x[..., b, :, 1:] - lattice.axis, dim=-1)
    rho0 = reference_radius(lattice)[b]
    return 1 - rho.mean(-2) / rho0.mean()


def pinch_depth(x: torch.Tensor, lattice: Lattice) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean_k, max_k)`` of :func:`pinch_profile` over ``k = 0..n``, each (...)."""
    prof = pinch_profile(x, lattice)
    return prof.mean(-1), prof.amax(-1)


def rotation_angles(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """Rotation of each node about the axis relative to its base angle,
    ``atan2(p0 × p, p0 · p)`` in (-π, π], (..., F, n+1); 0 for on-axis filaments."""
    x = _check(x, lattice)
    p = x[..., 1:] - lattice.axis
    p0, _, _ = frame(lattice)
    cross = p0[:, None, 0] * p[..., 1] - p0[:, None, 1] * p[..., 0]
    dot = (p0[:, None, :] * p).sum(-1)
    return torch.atan2(cross, dot)


def twist_profile(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """Mean rotation angle of the cross-section at each node layer, (..., n+1):
    ``ψ_k = mean_{f: ρ0>0} atan2(p0 × p[f,k], p0 · p[f,k])`` (counter-clockwise > 0)."""
    ang = rotation_angles(x, lattice)
    off = reference_radius(lattice) > 1e-12
    if not bool(off.any()):
        return ang.new_zeros(ang.shape[:-2] + (lattice.n + 1,))
    return ang[..., off, :].mean(-2)


def global_twist(x: torch.Tensor, lattice: Lattice) -> tuple[torch.Tensor, torch.Tensor]:
    """Global twist: ``(mean_k ψ_k, ψ_{k*})`` with ``k* = argmax_k |ψ_k|`` (signed), each (...)."""
    psi = twist_profile(x, lattice)
    k = psi.abs().argmax(-1, keepdim=True)
    return psi.mean(-1), psi.gather(-1, k)[..., 0]


def ring_index(lattice: Lattice) -> torch.Tensor:
    """Ring of each filament, 0 = innermost, (F,) int64.

    Axisymmetric: ``i - 1``. Cartesian: concentric rectangles, from the
    depth ``min(i-1, j-1, l-i, m-j)`` below the boundary (outer rectangle =
    highest ring). Triangulated: convex-hull peeling, points on the hull's edges included
    (hull = highest ring).
    """
    kind = lattice.kind
    if kind == "axisymmetric":
        return lattice.ij[:, 0].clone()
    if kind == "cartesian":
        i, j = lattice.ij[:, 0], lattice.ij[:, 1]
        depth = torch.minimum(torch.minimum(i, j), torch.minimum(lattice.l - 1 - i, lattice.m - 1 - j))
        return depth.max() - depth
    pts = lattice.base[:, 1:].detach().cpu().numpy()
    layer = np.full(len(pts), -1)
    remaining = np.arange(len(pts))
    depth = 0
    from scipy.spatial import ConvexHull, QhullError
    while len(remaining):
        if len(remaining) < 3:
            hull = remaining
        else:
            try:
                eq = ConvexHull(pts[remaining]).equations  # (facets, 3): a·p + b <= 0 inside
                dist = np.abs(pts[remaining] @ eq[:, :2].T + eq[:, 2]).min(axis=1)
                scale = np.ptp(pts[remaining], axis=0).max()
                hull = remaining[dist <= 1e-9 * scale]  # vertices and points on hull edges
            except QhullError:  # collinear leftovers: one last ring
                hull = remaining
        layer[hull] = depth
        remaining = np.setdiff1d(remaining, hull)
        depth += 1
    return torch.as_tensor(layer.max() - layer, dtype=torch.int64, device=lattice.base.device)


def ring_tangential(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """Mean tangential deflection ``d·ê_t`` of each ring over its filaments and nodes, (..., R)."""
    _, dt = radial_tangential(x, lattice)
    ring = ring_index(lattice)
    R = int(ring.max()) + 1
    m = dt.mean(-1)
    out = [m[..., ring == r].mean(-1) for r in range(R)]
    return torch.stack(out, dim=-1)


def handedness(x: torch.Tensor, lattice: Lattice, tol: float = 0.0) -> torch.Tensor:
    """Sign of each ring's mean tangential deflection, (..., R) in {-1, 0, +1}:
    +1 counter-clockwise about +x; 0 where ``|mean| <= tol``."""
    t = ring_tangential(x, lattice)
    return torch.where(t.abs() > tol, torch.sign(t), torch.zeros_like(t)).to(torch.int64)


def breakthrough_lines(x: torch.Tensor, lattice: Lattice, margin: float = 0.0) -> torch.Tensor:
    """Which lines of filaments break through the boundary, (..., J) bool.

    Axisymmetric (thesis 8.2.2): line ``j`` is the spoke of filaments
    ``(i, j)``, ``i = 1..l``; it breaks through when every one of them has
    ``ρ̄[f] > ρ0[f] + margin · h`` (:func:`mean_radius`; ``h`` the lattice
    spacing, :func:`spacing`). ``margin = 0`` is the thesis's definition word
    for word.

    Cartesian (the analogue, defined here): the "radius" is the signed
    distance from the mid-plane along a face's outward normal, and a spoke is
    the half-line of filaments from the mid-plane to that face. For each of
    the four faces (order: top, bottom, right, left) and each line crossing it
    (a column ``j`` for top/bottom, a row ``i`` for right/left), the filaments
    of that line with ``s0 = n̂·p0 >= 0`` must all have mean
    ``s̄ = mean_k n̂·(p0[f] + d'[f,k]) > s0 + margin · h``: the whole
    half-column bulges out through the face. ``d'`` is the deflection less
    the best rigid rotation of its layer (:func:`derotated_deflection`):
    unlike a circle's radius, a rectangle's faces move under a rigid
    rotation, which is not breakthrough. A pinch moves the face filaments
    inward, so it does not meet the criterion.
    ``J = 2 m + 2 l``. A direction with one filament has no faces (no lines).

    Triangulated lattices have no spokes: ``J = 0`` (no breakthrough measure).
    """
    x = _check(x, lattice)
    batch = x.shape[:-3]
    if lattice.kind == "axisymmetric":
        out = mean_radius(x, lattice) > reference_radius(lattice) + margin * spacing(lattice)  # (..., F)
        l, m = lattice.l, lattice.m
        return out.reshape(batch + (l, m)).all(-2)
    if lattice.kind != "cartesian":
        return torch.zeros(batch + (0,), dtype=torch.bool, device=x.device)
    p0, _, _ = frame(lattice)
    p = p0[:, None, :] + derotated_deflection(x, lattice)
    i, j = lattice.ij[:, 0], lattice.ij[:, 1]
    lines = []
    faces = []
    h = spacing(lattice)
    if lattice.l > 1:
        faces += [(1, 1.0, j, lattice.m), (1, -1.0, j, lattice.m)]
    if lattice.m > 1:
        faces += [(0, 1.0, i, lattice.l), (0, -1.0, i, lattice.l)]
    for c, sgn, line_of, count in faces:
        s = sgn * p[..., c].mean(-1)  # (..., F)
        s0 = sgn * p0[:, c]
        ok = (s > s0 + margin * h) | (s0 < -1e-12)  # filaments on the far half do not count
        for ln in range(count):
            lines.append(ok[..., line_of == ln].all(-1))
    if not lines:
        return torch.zeros(batch + (0,), dtype=torch.bool, device=x.device)
    return torch.stack(lines, dim=-1)


def breakthrough(x: torch.Tensor, lattice: Lattice, margin: float = 0.0) -> torch.Tensor:
    """True where some line breaks through (:func:`breakthrough_lines`), (...)."""
    lines = breakthrough_lines(x, lattice, margin)
    return lines.any(-1) if lines.shape[-1] else torch.zeros(lines.shape[:-1], dtype=torch.bool, device=x.device)


def derotated_deflection(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """Deflection less the best rigid rotation of each node layer about the axis, (..., F, n+1, 2).

    Per layer ``k``, ``ψ_k = atan2(Σ_f p0 × p, Σ_f p0 · p)`` (the least-squares
    rotation angle) and ``d'[f,k] = p[f,k] - R(ψ_k) p0[f]``. A rigidly twisted
    bundle has ``d' = 0``.
    """
    x = _check(x, lattice)
    p = x[..., 1:] - lattice.axis
    p0, _, _ = frame(lattice)
    cross = (p0[:, None, 0] * p[..., 1] - p0[:, None, 1] * p[..., 0]).sum(-2)  # (..., n+1)
    dot = (p0[:, None, :] * p).sum(-1).sum(-2)
    psi = torch.atan2(cross, dot)[..., None, :]  # (..., 1, n+1)
    c, s_ = torch.cos(psi), torch.sin(psi)
    rot = torch.stack((c * p0[:, None, 0] - s_ * p0[:, None, 1], s_ * p0[:, None, 0] + c * p0[:, None, 1]), -1)
    return p - rot


def nonaffine_deflection(x: torch.Tensor, lattice: Lattice) -> torch.Tensor:
    """Deflection that no uniform in-plane deformation of the cross-section explains, (..., F, n+1, 2).

    Per node layer ``k``, the linear map ``A_k`` (2×2) that best fits
    ``d[f,k] ≈ A_k p0[f]`` over all filaments (least squares) is removed:
    ``d'[f,k] = d[f,k] - A_k p0[f]``. A uniform pinch (compression), a rigid
    rotation per layer (twist) or a shear give ``d' = 0``; filaments buckling
    on their own (internal buckling) or a whole-bundle lateral shift (global
    buckling) do not. With fewer than 3 filaments off the axis no map is fitted.
    """
    d = deflection(x, lattice)
    p0, _, _ = frame(lattice)
    off = reference_radius(lattice) > 1e-12
    if int(off.sum()) < 3:
        return d
    G = p0.T @ p0  # (2, 2)
    if float(torch.linalg.det(G)) <= 1e-12 * float(G.trace()) ** 2:
        return d
    # A_k^T = (P0^T P0)^{-1} P0^T D_k for every layer at once.
    At = torch.linalg.solve(G, torch.einsum("fa,...fkb->...kab", p0, d))  # (..., n+1, 2, 2)
    fit = torch.einsum("fa,...kab->...fkb", p0, At)
    return d - fit


def affine_squeeze(x: torch.Tensor, lattice: Lattice, mask: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """How much of the deflection of the filaments ``mask`` (default: the interior, off the
    boundary) is a pure in-plane strain of each cross-section, such as a pinch's squeeze.

    Per node layer ``k``, the symmetric 2×2 map ``S_k`` (no rotation part) that best fits
    ``d[f,k] ≈ S_k p0[f]`` over the filaments of ``mask`` (least squares) is found; a uniform
    radial squeeze is ``S_k = -s_k I``, an unequal face pinch ``diag(-s_y, -s_z)``. A rigid
    turn of the section, rings turning by different amounts or opposite ways (torsional
    buckling), and filaments buckling on their own are not symmetric maps and stay in the
    residual ``d - S_k p0``.

    Returns:
        ``(ratio, strain, residual)``: ``ratio`` (...) the residual's RMS over the deflection's
        RMS (layers 1..n of the ``mask`` filaments; 0 where nothing moved), in [0, 1]: 0 for an
        exact affine squeeze, 1 for a deflection with no affine-strain part; ``strain`` (..., n+1)
        the mean normal strain ``tr(S_k)/2`` of each layer (< 0: squeezed); ``residual``
        (..., F, n+1, 2), zero off ``mask``.
    """
    d = deflection(x, lattice)
    p0, _, _ = frame(lattice)
    if mask is None:
        mask = ~lattice.boundary
        if not bool(mask.any()):
            mask = torch.ones_like(lattice.boundary)
    w = mask.to(d.dtype)
    y, z = p0[:, 0] * w, p0[:, 1] * w
    # normal equations of d_y = a y + b z, d_z = b y + c z over the masked filaments
    yy, yz, zz = (y * y).sum(), (y * z).sum(), (z * z).sum()
    G = torch.stack([torch.stack([yy, yz, torch.zeros_like(yy)]),
                     torch.stack([yz, yy + zz, yz]),
                     torch.stack([torch.zeros_like(yy), yz, zz])])
    dm = d * w[:, None, None]
    rhs = torch.stack([torch.einsum("f,...fk->...k", y, dm[..., 0]),
                       torch.einsum("f,...fk->...k", z, dm[..., 0]) + torch.einsum("f,...fk->...k", y, dm[..., 1]),
                       torch.einsum("f,...fk->...k", z, dm[..., 1])], dim=-1)  # (..., n+1, 3)
    if float(torch.linalg.det(G)) <= 1e-12 * float(G.trace()) ** 3:
        abc = torch.zeros_like(rhs)  # fewer than 2 independent directions: no map is fitted
    else:
        abc = torch.linalg.solve(G, rhs.unsqueeze(-1)).squeeze(-1)
    a, b, c = abc[..., 0], abc[..., 1], abc[..., 2]  # (..., n+1)
    fit = torch.stack((a[..., None, :] * p0[:, None, 0] + b[..., None, :] * p0[:, None, 1],
                       b[..., None, :] * p0[:, None, 0] + c[..., None, :] * p0[:, None, 1]), dim=-1)
    res = (d - fit) * w[:, None, None]
    num = (res[..., 1:, :] ** 2).sum((-1, -2, -3))
    den = (dm[..., 1:, :] ** 2).sum((-1, -2, -3))
    ratio = torch.where(den > 0, torch.sqrt(num / torch.where(den > 0, den, torch.ones_like(den))),
                        torch.zeros_like(den))
    return ratio.clamp(max=1.0), (a + c) / 2, res


def spacing(lattice: Lattice) -> float:
    """The smallest reference distance between neighbouring filaments (pairs); 1 for a single filament."""
    if lattice.pairs.shape[0] == 0:
        return 1.0
    yz = lattice.base[:, 1:]
    return float(torch.linalg.vector_norm(yz[lattice.pairs[:, 0]] - yz[lattice.pairs[:, 1]], dim=-1).min())


__all__ = ["frame", "reference_radius", "end_shortening", "deflection", "max_deflection", "radial_tangential",
           "buckling_direction", "mean_radius", "pinch_profile", "pinch_depth", "rotation_angles", "twist_profile",
           "global_twist", "ring_index", "ring_tangential", "handedness", "breakthrough_lines", "breakthrough",
           "nonaffine_deflection", "derotated_deflection", "spacing"]
