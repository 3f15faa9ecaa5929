"""Boundary conditions at the far end (docs/model.md §4). Node 0 is always fixed
by construction; these are penalties on the last node and the end edges."""
from __future__ import annotations

import torch

from .energy.base import EnergyTerm, per_scene
from .geometry import Geometry, half_angle_ratio


class BoundaryCondition(EnergyTerm):
    """Marker base class: a boundary condition is an energy term."""


class Pinned(BoundaryCondition):
    """``E = C3 Σ_f |P(x[f,n]) - R(twist) P(base[f])|²``: the end node keeps its
    cross-section position (turned through ``twist`` about the axis, counter-
    clockwise about +x). ``P`` is the (y, z) part relative to the lattice axis."""

    name = "pinned"

    def __init__(self, c3=1e3, twist=0.0):
        super().__init__()
        self.coefficient("c3", c3, nonnegative=True, label="c3")
        self.coefficient("twist", twist, nonnegative=False, label="twist")

    def is_zero(self) -> bool:
        return bool((self.c3 == 0).all())

    def target(self, lattice) -> torch.Tensor:
        """``R(twist) P(base)``, shape (..., F, 2)."""
        p = lattice.base[:, 1:] - lattice.axis
        c, s = torch.cos(per_scene(self.twist, 1)), torch.sin(per_scene(self.twist, 1))
        return torch.stack((c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]), dim=-1)

    def energy(self, geom: Geometry) -> torch.Tensor:
        lat = geom.lattice
        end = geom.xc[..., 1:, :, -1] - lat.axis[:, None]  # (..., 2, F)
        return self.c3 * ((end - self.target(lat).transpose(-1, -2)) ** 2).sum((-1, -2))


class Clamped(BoundaryCondition):
    """The thesis's clamp: ``E = C3 Σ_f (θ[f,1]² + φ[f,1]² + θ[f,n]² + φ[f,n]²)``.

    It makes the first and last edges rigid along +x, so the clamped length is
    ``L - r`` and the Euler load tends to ``4π²B/(L-r)²`` (docs/model.md §4)."""

    name = "clamped"

    def __init__(self, c3=1e3):
        super().__init__()
        self.coefficient("c3", c3, nonnegative=True, label="c3")

    def is_zero(self) -> bool:
        return bool((self.c3 == 0).all())

    def energy(self, geom: Geometry) -> torch.Tensor:
        ends = geom.q[..., :, :, [0, -1]]
        return self.c3 * (ends ** 2).sum((-1, -2, -3))


class ClampedJoint(BoundaryCondition):
    """A fixed tangent ``ê_x`` beyond each end, bent over half a segment:
    ``E = Σ_f (4 B_f / r)(ρ(ê_x, t[f,1]) + ρ(t[f,n], ê_x))``,
    ``ρ(a, b) = |a-b|²/|a+b|²``. ``B_f`` comes from the model's
    :class:`~torchbundle.Bending`; Euler loads converge as O(1/n²)."""

    name = "clamped_joint"

    def __init__(self):
        super().__init__()
        self.bending = None  # set by Model.__init__

    def attach(self, bending) -> None:
        # Held outside the module tree: the Bending term is already a child of the model.
        object.__setattr__(self, "bending", bending)

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.bending is None:
            raise ValueError("ClampedJoint needs a Bending term in the same Model")
        th, ph = geom.theta, geom.phi
        ends_th, ends_ph = th[..., [0, -1]], ph[..., [0, -1]]
        zero = torch.zeros_like(ends_th)
        rho = half_angle_ratio(zero, zero, ends_th, ends_ph).sum(-1)  # (..., F)
        b = self.bending.stiffness(geom.lattice)
        return (4.0 / geom.lattice.r) * (b * rho).sum(-1)
