"""Shape measures used by the calibration search (and by its README).

Every measure takes node positions ``x`` of shape ``(S, F, n+1, 3)`` (a batch
of scenes, docs/model.md §1) and the lattice, and returns one number per scene
(``(S,)``) or per ring (``(S, l)``). They are defined here, not taken from
``torchbundle.analysis``, so that the search does not depend on code that was
written in parallel with it.

Definitions (``u`` is a node's displacement from its filament's base point,
``ρ`` the distance from the lattice axis, ``ê_r, ê_α`` the radial and
tangential unit vectors of the filament's *base* point in the (y, z) plane):

- ``end_shortening``: mean over filaments of ``(L - x[f,n,0]) / L``; above 1
  the filaments fold back.
- ``pinch_depth``: the narrowest section of the boundary, as a fraction of its
  radius: ``max_k mean_{f∈boundary} (ρ0_f - ρ[f,k]) / ρ0_f`` (> 0 inward).
- ``boundary_outward``: the largest outward radial displacement of a boundary
  node, ``max_{f∈boundary,k} (ρ[f,k] - ρ0_f)``, in units of the bundle radius.
- ``interior_deflection``: the largest transverse displacement ``|u_yz|`` of an
  interior (non-boundary) node, in units of the bundle radius.
- ``ring_profile`` (axisymmetric): per ring ``i``, the mean radial ``u·ê_r``
  and mean tangential ``u·ê_α`` displacement over ``j`` and ``k``, and their
  RMS. The sign of the tangential mean is the ring's sense (+ = counter-
  clockwise about +x); ``|mean_t| / rms_t`` near 1 means every filament of
  the ring buckled the same way.
- ``breakthrough`` (axisymmetric, thesis 8.2.2): some angular index ``j`` for
  which every filament ``(i, j)`` has a mean (over ``k``) radial distance
  greater than its undeformed one.
- ``end_rotation``: mean angle (radians, counter-clockwise about +x) through
  which the end nodes of the boundary filaments turned about the axis.
- ``end_spread``: mean distance of the end nodes from the axis over the mean
  distance of the base points (1 = end section keeps its size; > 1 diverges).
- ``end_spring_stretch``: the largest relative stretch ``d/d0 - 1`` of a
  straight spring between end nodes (the divergence of neighbouring ends).
- ``twist_monotone``: fraction of the length over which the mean rotation
  angle of the cross-section grows monotonically (1 = helical twist).
"""
from __future__ import annotations

import math

import torch


def _frames(lattice):
    p0 = lattice.base[:, 1:] - lattice.axis  # (F, 2)
    rho0 = p0.norm(dim=-1)
    safe = torch.where(rho0 > 0, rho0, torch.ones_like(rho0))
    er = p0 / safe[:, None]
    er = torch.where((rho0 > 0)[:, None], er, torch.zeros_like(er))
    ea = torch.stack((-er[:, 1], er[:, 0]), dim=-1)
    return p0, rho0, er, ea


def scale(lattice) -> float:
    """The bundle radius: the largest distance of a base point from the axis."""
    return float(_frames(lattice)[1].max())


def end_shortening(x, lattice):
    return ((lattice.length - x[..., -1, 0]) / lattice.length).mean(-1)


def radial(x, lattice):
    """``ρ`` (S, F, n+1)."""
    return (x[..., 1:] - lattice.axis).norm(dim=-1)


def pinch_depth(x, lattice):
    _, rho0, _, _ = _frames(lattice)
    b = lattice.boundary
    rel = (rho0[b][:, None] - radial(x, lattice)[..., b, 1:]) / rho0[b][:, None]  # (S, B, n)
    return rel.mean(-2).amax(-1)


def boundary_outward(x, lattice):
    _, rho0, _, _ = _frames(lattice)
    b = lattice.boundary
    out = radial(x, lattice)[..., b, 1:] - rho0[b][:, None]
    return out.flatten(-2).amax(-1) / scale(lattice)


def interior_deflection(x, lattice):
    inner = ~lattice.boundary
    if not bool(inner.any()):
        return x.new_zeros(x.shape[:-3])
    u = x[..., inner, 1:, 1:] - lattice.base[inner][:, None, 1:]
    return u.norm(dim=-1).flatten(-2).amax(-1) / scale(lattice)


def ring_profile(x, lattice):
    """Per ring: (mean_r, mean_t, rms_r, rms_t), each (S, l), in units of the radius."""
    _, _, er, ea = _frames(lattice)
    u = x[..., 1:, 1:] - lattice.base[:, None, 1:]  # (S, F, n, 2)
    ur = (u * er[:, None, :]).sum(-1)
    ut = (u * ea[:, None, :]).sum(-1)
    l, m = lattice.l, lattice.m
    shp = ur.shape[:-2] + (l, m * lattice.n)
    ur, ut = ur.reshape(shp), ut.reshape(shp)
    R = scale(lattice)
    return (ur.mean(-1) / R, ut.mean(-1) / R, ur.pow(2).mean(-1).sqrt() / R, ut.pow(2).mean(-1).sqrt() / R)


def breakthrough(x, lattice):
    """Thesis 8.2.2, axisymmetric: (S,) bool."""
    _, rho0, _, _ = _frames(lattice)
    mean_rho = radial(x, lattice)[..., 1:].mean(-1)  # (S, F)
    out = (mean_rho > rho0).reshape(mean_rho.shape[:-1] + (lattice.l, lattice.m))
    return out.all(-2).any(-1)


def _angles(x, lattice):
    """Rotation angle of every node about the axis relative to its base point (S, F, n+1)."""
    p0, rho0, _, _ = _frames(lattice)
    p = x[..., 1:] - lattice.axis
    cross = p0[:, None, 0] * p[..., 1] - p0[:, None, 1] * p[..., 0]
    dot = (p0[:, None, :] * p).sum(-1)
    ang = torch.atan2(cross, dot)
    return torch.where((rho0 > 0)[:, None], ang, torch.zeros_like(ang))


def end_rotation(x, lattice):
    return _angles(x, lattice)[..., lattice.boundary, -1].mean(-1)


def end_spread(x, lattice):
    _, rho0, _, _ = _frames(lattice)
    return radial(x, lattice)[..., -1].mean(-1) / rho0.mean()


def end_spring_stretch(x, lattice):
    a, b = lattice.pairs[:, 0], lattice.pairs[:, 1]
    d0 = (lattice.base[b] - lattice.base[a]).norm(dim=-1)
    d = (x[..., b, -1, :] - x[..., a, -1, :]).norm(dim=-1)
    return (d / d0 - 1).amax(-1)


def twist_monotone(x, lattice):
    ang = _angles(x, lattice)[..., lattice.boundary, :].mean(-2)  # (S, n+1)
    d = ang[..., 1:] - ang[..., :-1]
    sense = torch.sign(ang[..., -1:])
    return ((d * sense) > 0).to(x.dtype).mean(-1)


def summary(x, lattice) -> list[dict]:
    """All measures of a batch, one dict per scene (plain floats)."""
    out = {
        "end_shortening": end_shortening(x, lattice),
        "pinch_depth": pinch_depth(x, lattice),
        "boundary_outward": boundary_outward(x, lattice),
        "interior_deflection": interior_deflection(x, lattice),
        "end_rotation": end_rotation(x, lattice),
        "end_spread": end_spread(x, lattice),
        "end_spring_stretch": end_spring_stretch(x, lattice),
        "twist_monotone": twist_monotone(x, lattice),
    }
    S = x.shape[0]
    rows = [{k: float(v[s]) for k, v in out.items()} for s in range(S)]
    if lattice.kind == "axisymmetric":
        bt = breakthrough(x, lattice)
        mr, mt, rr, rt = ring_profile(x, lattice)
        for s in range(S):
            rows[s]["breakthrough"] = bool(bt[s])
            rows[s]["ring_radial_mean"] = [round(float(v), 5) for v in mr[s]]
            rows[s]["ring_tangential_mean"] = [round(float(v), 5) for v in mt[s]]
            rows[s]["ring_radial_rms"] = [round(float(v), 5) for v in rr[s]]
            rows[s]["ring_tangential_rms"] = [round(float(v), 5) for v in rt[s]]
    else:
        for s in range(S):
            rows[s]["breakthrough"] = rows[s]["boundary_outward"] > BREAKTHROUGH_OUTWARD
    return rows


# Cartesian analogue of thesis 8.2.2 (which needs an angular index): a boundary
# node has moved outward by more than a tenth of the bundle radius.
BREAKTHROUGH_OUTWARD = 0.1


def label(row: dict, kind: str) -> str:
    """A coarse behaviour label from the measures (criteria in README.md)."""
    if not math.isfinite(row["end_shortening"]) or row["end_shortening"] > 0.5:
        return "collapsed"
    if kind == "axisymmetric":
        rt, rr = row["ring_tangential_rms"][:-1], row["ring_radial_rms"][:-1]
        torsional = [t > max(0.02, r) for t, r in zip(rt, rr)]
    else:
        torsional = []
    if row["breakthrough"]:
        return "breakthrough"
    if any(torsional):
        return "torsional"
    if row["interior_deflection"] > 0.05:
        return "internal"
    if row["pinch_depth"] > 0.02:
        return "pinched"
    return "unbuckled"
