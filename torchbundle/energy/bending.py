"""Bending energy of the filaments (docs/model.md §3, thesis (5.4))."""
from __future__ import annotations

import torch

from ..defaults import B_EXT, B_INT
from ..geometry import Geometry, chord_ratio, half_angle_ratio
from .base import EnergyTerm, per_scene


class Bending(EnergyTerm):
    """``E_b = Σ_f Σ_{k=1..n-1} (2 B_f / r) (1 - p)/(1 + p)``, ``p = t_k·t_{k+1}``.

    ``B_f = b_ext`` on the lattice's stiff (sheath) filaments, else ``b_int``.
    For small angles this is ``(B/2) ∫ κ² ds``.
    """

    name = "bending"

    def __init__(self, b_int=B_INT, b_ext=B_EXT):
        super().__init__()
        self.coefficient("b_int", b_int, nonnegative=True, label="b_int")
        self.coefficient("b_ext", b_ext, nonnegative=True, label="b_ext")

    def stiffness(self, lattice) -> torch.Tensor:
        """``B_f``, shape (..., F)."""
        return torch.where(lattice.stiff, per_scene(self.b_ext, 1), per_scene(self.b_int, 1))

    def is_zero(self) -> bool:
        return bool((self.b_int == 0).all() and (self.b_ext == 0).all())

    def density(self, geom: Geometry) -> torch.Tensor:
        """``(1-p)/(1+p)`` per joint, (..., F, n-1).

        In float64, docs/model.md's ``|t-t'|²/|t+t'|²`` from the tangents the other
        terms use too (no trig of its own: in a compiled graph this is most of
        the bending's cost); in lower precisions the haversine form, which
        keeps full precision at every joint angle
        (:func:`~torchbundle.geometry.chord_ratio` gives the trade-off)."""
        if geom.q.dtype == torch.float64:
            return chord_ratio(geom.tc)
        th, ph = geom.theta, geom.phi
        return half_angle_ratio(th[..., :-1], ph[..., :-1], th[..., 1:], ph[..., 1:])

    def energy(self, geom: Geometry) -> torch.Tensor:
        per_filament = self.density(geom).sum(-1)  # (..., F)
        lat = geom.lattice
        stiff = lat.stiff.to(per_filament.dtype)
        e_ext = (per_filament * stiff).sum(-1)
        e_int = (per_filament * (1 - stiff)).sum(-1)
        return (2.0 / lat.r) * (self.b_int * e_int + self.b_ext * e_ext)
