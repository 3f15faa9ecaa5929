"""A user-written energy term: a rigid confining tube around the bundle.

This module is the worked example of torchbundle's extension point
(README "Beyond the thesis"; torchbundle/energy/base.py): a term is a
subclass of :class:`torchbundle.EnergyTerm` that returns one energy per
scene from the geometry, with its coefficients registered by
:meth:`~torchbundle.EnergyTerm.coefficient`. Autograd gives its gradient;
``tb.testing`` checks it (``test_confining_tube.py``).

A nerve fascicle sits inside its perineurium, and an axon bundle inside a
cell; here a rigid circular tube of radius ``R`` about the bundle axis
pushes back on every node that crosses it:

    E = c Σ_f Σ_{k=1..n} max(0, ρ[f,k] − R)²,   ρ = |(y, z) − axis|

(C¹: a quadratic barrier that starts with zero slope at the wall.)
"""
from __future__ import annotations

import torch

import torchbundle as tb
from torchbundle.geometry import safe_norm


class ConfiningTube(tb.EnergyTerm):
    """A rigid tube of radius ``radius`` about the lattice's axis.

    Args:
        c: wall stiffness (energy / length²), ≥ 0; a number or one per scene (S,).
        radius: the tube's radius; ``None`` puts the wall ``clearance``
            outside the outermost base point.
        clearance: gap between the outermost filament and the wall when
            ``radius`` is None (≥ 0).

    Energy name ``"tube"``; shape ``(...)`` for states ``(..., 2, F, n)``.
    """

    name = "tube"
    supports = None  # any lattice: it only needs base points and the axis

    def __init__(self, c=1.0, radius=None, clearance: float = 0.05):
        super().__init__()
        self.coefficient("c", c, nonnegative=True)
        if radius is not None and not (isinstance(radius, (int, float)) and radius > 0):
            raise ValueError(f"radius must be a positive number or None, got {radius!r}")
        if not (isinstance(clearance, (int, float)) and clearance >= 0):
            raise ValueError(f"clearance must be a number >= 0, got {clearance!r}")
        self.radius, self.clearance = radius, float(clearance)

    def is_zero(self) -> bool:
        return bool((self.c == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)  # checks `supports`
        rho0 = safe_norm(lattice.base[:, 1:] - lattice.axis)
        R = float(rho0.max()) + self.clearance if self.radius is None else float(self.radius)
        if R < float(rho0.max()):
            raise ValueError(f"radius={R:g} is inside the bundle (outermost filament at {float(rho0.max()):g})")
        # A buffer, so model.to(dtype/device) moves it with everything else.
        self.register_buffer("wall", torch.tensor(R, dtype=lattice.base.dtype))

    def energy(self, geom: tb.Geometry) -> torch.Tensor:
        rho = safe_norm(geom.x[..., 1:, 1:] - geom.lattice.axis)  # (..., F, n), nodes k = 1..n
        over = torch.relu(rho - self.wall)
        # self.c is () or (S,): reduce to (...) before scaling, so a (S,) c meets a (S,) batch.
        return self.c * (over ** 2).sum((-1, -2))
