"""Load potentials (docs/model.md §3, thesis 5.4): axial, pinch, radial pinch, rotation.

Each is the work potential of a dead load: a force ``F`` on a node gives
``E = -F·u``, with ``u`` the node's displacement from its reference position.
"""
from __future__ import annotations

import torch

from ..geometry import Geometry, safe_norm
from .base import EnergyTerm, node_weights, per_scene


class AxialLoad(EnergyTerm):
    """Compressive end load (the thesis's "lateral force"): a force ``-N_x ê_x``
    on every end node, ``E = N_x Σ_f (x[f,n] - x_0[f,n])·ê_x = -N_x Σ_f δ_f``
    with ``x_0[f,n]·ê_x = L`` the reference end and ``δ_f ≥ 0`` the end
    shortening: zero at ``q = 0``. (The thesis writes ``N_x Σ x[f,n]``, which
    differs by the constant ``N_x F L``.) Not scaled: a force per end node
    under either ``scaling``."""

    name = "axial"

    def __init__(self, force=0.0):
        super().__init__()
        self.coefficient("force", force, nonnegative=False, label="force (N_x)")

    def is_zero(self) -> bool:
        return bool((self.force == 0).all())

    def energy(self, geom: Geometry) -> torch.Tensor:
        lat = geom.lattice
        return self.force * (geom.xc[..., 0, :, -1] - lat.length).sum(-1)


class PinchLoad(EnergyTerm):
    """Inward pinch on the faces of a Cartesian bundle, nodes ``k = 1..n``:
    ``E = N_y (Σ_right w_k u_y - Σ_left w_k u_y) + N_z (Σ_top w_k u_z - Σ_bottom w_k u_z)``,
    ``u = x - base`` (zero at ``q = 0``), ``w_k`` the node weights of the
    model's ``scaling`` (module docstring): ``N_y``, ``N_z`` are forces per
    unit length (default) or per node (``"thesis"``)."""

    name = "pinch"
    supports = ("cartesian",)

    def __init__(self, force_y=0.0, force_z=0.0):
        super().__init__()
        self.coefficient("force_y", force_y, nonnegative=False, label="force_y (N_y)")
        self.coefficient("force_z", force_z, nonnegative=False, label="force_z (N_z)")

    def is_zero(self) -> bool:
        return bool((self.force_y == 0).all() and (self.force_z == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        self.register_buffer("weights", node_weights(lattice, self.scaling))

    def energy(self, geom: Geometry) -> torch.Tensor:
        lat = geom.lattice
        u = ((geom.xc[..., 1:, :, :] - lat.base[:, 1:].t()[..., None]) * self.weights).sum(-1)  # Σ_k w u, (..., 2, F)
        sy = (u[..., 0, :] * lat.face_y).sum(-1)
        sz = (u[..., 1, :] * lat.face_z).sum(-1)
        return self.force_y * sy + self.force_z * sz


def radial_distance(x: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """``ρ``: distance of nodes (..., 3) from the bundle axis through ``axis``
    (y, z), parallel to x; finite gradient at ``ρ = 0``."""
    return safe_norm(x[..., 1:] - axis)


class RadialPinchLoad(EnergyTerm):
    """Inward radial pinch on the outer boundary, nodes ``k = 1..n``:
    ``E = N_p Σ_{f∈boundary} Σ_k w_k (ρ[f,k] - ρ[f,0])`` (zero at ``q = 0``),
    ``w_k`` the node weights of the model's ``scaling``: ``N_p`` is a force
    per unit length (default) or per node (``"thesis"``)."""

    name = "radial_pinch"
    supports = ("axisymmetric", "triangulated")

    def __init__(self, force=0.0):
        super().__init__()
        self.coefficient("force", force, nonnegative=False, label="force (N_p)")

    def is_zero(self) -> bool:
        return bool((self.force == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        self.register_buffer("index", torch.nonzero(lattice.boundary).flatten())
        self.register_buffer("rho0", radial_distance(lattice.base[self.index], lattice.axis))  # (B,)
        self.register_buffer("weights", node_weights(lattice, self.scaling))

    def energy(self, geom: Geometry) -> torch.Tensor:
        yz = geom.xc[..., 1:, :, :].index_select(geom.xc.ndim - 2, self.index) - geom.lattice.axis[:, None, None]
        rho = safe_norm(yz, dim=-3)  # (..., B, n), nodes k = 1..n
        return self.force * ((rho - self.rho0[:, None]) * self.weights).sum((-1, -2))


class RotationLoad(EnergyTerm):
    """Counter-clockwise tangential force about +x on boundary filaments:
    ``E = -N_rot Σ_f Σ_{k=1..n} w_k ê_f·(x[f,k] - base[f])`` (``ê_f`` from the
    lattice, ``⊥ ê_x``, so zero at ``q = 0``), ``w_k`` the node weights of the
    model's ``scaling``: ``N_rot`` is a force per unit length (default) or
    per node (``"thesis"``)."""

    name = "rotation"

    def __init__(self, force=0.0):
        super().__init__()
        self.coefficient("force", force, nonnegative=False, label="force (N_rot)")

    def is_zero(self) -> bool:
        return bool((self.force == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        self.register_buffer("weights", node_weights(lattice, self.scaling))

    def energy(self, geom: Geometry) -> torch.Tensor:
        lat = geom.lattice
        u = ((geom.xc - lat.base.t()[..., None]) * self.weights).sum(-1)  # Σ_k w_k (x[f,k] - base[f]), (..., 3, F)
        return -self.force * (u * lat.tangent.t()).sum((-1, -2))


__all__ = ["AxialLoad", "PinchLoad", "RadialPinchLoad", "RotationLoad", "radial_distance", "per_scene"]
