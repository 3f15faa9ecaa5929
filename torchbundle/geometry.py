"""Angles -> tangents -> nodes (MODEL.md §1), and the geometry a term sees."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .lattice import Lattice


def tangents(q: torch.Tensor) -> torch.Tensor:
    """Unit tangents ``(cos θ cos φ, sin θ cos φ, sin φ)``, (..., F, n, 3) from q (..., 2, F, n)."""
    theta, phi = q[..., 0, :, :], q[..., 1, :, :]
    cphi = torch.cos(phi)
    return torch.stack((torch.cos(theta) * cphi, torch.sin(theta) * cphi, torch.sin(phi)), dim=-1)


def positions(t: torch.Tensor, base: torch.Tensor, r: float) -> torch.Tensor:
    """Nodes ``x[f,k] = base[f] + r Σ_{s≤k} t[f,s]``, (..., F, n+1, 3)."""
    steps = torch.cumsum(t, dim=-2) * r
    zero = torch.zeros_like(steps[..., :1, :])
    return torch.cat((zero, steps), dim=-2) + base[:, None, :]


def half_angle_ratio(theta1, phi1, theta2, phi2):
    """``(1 - p)/(1 + p)`` with ``p = t1·t2``, from the angles, cancellation-free.

    ``1 - p = 2 sin²((φ1-φ2)/2) + 2 cos φ1 cos φ2 sin²((θ1-θ2)/2)`` (the
    haversine form). It equals MODEL.md §3's ``|t1-t2|²/|t1+t2|²``, and, like
    it, keeps full relative precision at small angles, where ``1 - p`` would
    cancel. Near a fold (``p -> -1``) the denominator ``1 + p = 2 - (1 - p)``
    is clamped at a tiny positive value, so the energy is huge but finite and
    the gradient never NaN: a line search backs away from such a trial step.
    """
    one_minus_p = 2 * torch.sin(0.5 * (phi1 - phi2)) ** 2 + 2 * torch.cos(phi1) * torch.cos(phi2) * torch.sin(
        0.5 * (theta1 - theta2)) ** 2
    tiny = torch.finfo(one_minus_p.dtype).tiny ** 0.5 if one_minus_p.dtype == torch.float64 else 1e-30
    one_plus_p = torch.clamp_min(2 - one_minus_p, tiny)
    return one_minus_p / one_plus_p


def safe_norm(v: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``|v|`` with a finite (zero) gradient at ``v = 0`` (the double-where trick)."""
    sq = (v * v).sum(dim)
    nonzero = sq > 0
    return torch.where(nonzero, torch.sqrt(torch.where(nonzero, sq, torch.ones_like(sq))), torch.zeros_like(sq))


@dataclass
class Geometry:
    """What an energy term sees of a state.

    q: (..., 2, F, n) angles; t: (..., F, n, 3) unit tangents;
    x: (..., F, n+1, 3) nodes; lattice: the lattice (index tensors, base, ...).
    """

    q: torch.Tensor
    t: torch.Tensor
    x: torch.Tensor
    lattice: Lattice

    # Shared slices (views): x_before = nodes k-1 and x_after = nodes k of
    # slices k = 1..n, each (..., F, n, 3). Every term that needs them takes
    # the same view, so autograd materialises each slice's backward once.
    x_before: torch.Tensor = field(default=None, repr=False)
    x_after: torch.Tensor = field(default=None, repr=False)

    def __post_init__(self):
        if self.x_before is None:
            self.x_before = self.x[..., :-1, :]
        if self.x_after is None:
            self.x_after = self.x[..., 1:, :]

    @property
    def theta(self) -> torch.Tensor:
        return self.q[..., 0, :, :]

    @property
    def phi(self) -> torch.Tensor:
        return self.q[..., 1, :, :]

    @property
    def batch_shape(self) -> torch.Size:
        return self.q.shape[:-3]

    @classmethod
    def from_angles(cls, q: torch.Tensor, lattice: Lattice) -> "Geometry":
        t = tangents(q)
        return cls(q=q, t=t, x=positions(t, lattice.base, lattice.r), lattice=lattice)
