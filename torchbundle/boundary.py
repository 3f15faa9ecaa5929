"""Boundary conditions at the ends (docs/model.md §4). Node 0 is always fixed by
construction (the base is pinned); these are penalties on the last node and
on the end edges. Each takes ``end``: ``"base"`` (node 0 and edge 1),
``"far"`` (node n and edge n) or ``"both"``.

=================  ==========================================  ==============
ends               terms                                        Euler load
=================  ==========================================  ==============
clamped–free       ``ClampedJoint(end="base")``                 π²B/(4L²)
pinned–pinned      ``Pinned()``                                 π²B/L²
clamped–pinned     ``ClampedJoint(end="base")``, ``Pinned()``   ≈ 2.046π²B/L²
clamped–clamped    ``ClampedJoint()``, ``Pinned()``             4π²B/L²
=================  ==========================================  ==============

(tests/test_boundary.py measures each, O(1/n²) with the joint clamp;
docs/model-physics.md §4.) The penalties' ``c3`` defaults to 100
(``torchbundle.defaults.C3``, the value both calibrations chose).
"""
from __future__ import annotations

import torch

from .defaults import C3, CLAMP, CLAMPS
from .energy.base import EnergyTerm, per_scene
from .geometry import Geometry, half_angle_ratio


ENDS = ("base", "far", "both")


def check_end(end) -> str:
    if not isinstance(end, str) or end not in ENDS:
        raise ValueError(f"end must be one of {ENDS}, got {end!r}")
    return end


def end_edges(end: str) -> list[int]:
    """Indices of the end edges that ``end`` acts on: [0], [-1] or [0, -1]."""
    return {"base": [0], "far": [-1], "both": [0, -1]}[end]


class BoundaryCondition(EnergyTerm):
    """Marker base class: a boundary condition is an energy term."""


class Pinned(BoundaryCondition):
    """``E = C3 Σ_f |P(x[f,n]) - R(twist) P(base[f])|²``: the end node keeps its
    cross-section position (turned through ``twist`` about the axis, counter-
    clockwise about +x). ``P`` is the (y, z) part relative to the lattice axis.

    ``end``: ``"far"`` (default) or ``"both"`` penalise node ``n`` as above;
    the base (node 0) is pinned by construction, so ``end="base"`` adds
    nothing (its energy is zero and :meth:`is_zero` is True) and exists so that
    a scene can name each end's condition."""

    name = "pinned"

    def __init__(self, c3=C3, twist=0.0, end: str = "far"):
        super().__init__()
        self.coefficient("c3", c3, nonnegative=True, label="c3")
        self.coefficient("twist", twist, nonnegative=False, label="twist")
        self.end = check_end(end)

    def is_zero(self) -> bool:
        return self.end == "base" or bool((self.c3 == 0).all())

    def target(self, lattice) -> torch.Tensor:
        """``R(twist) P(base)``, shape (..., F, 2)."""
        p = lattice.base[:, 1:] - lattice.axis
        c, s = torch.cos(per_scene(self.twist, 1)), torch.sin(per_scene(self.twist, 1))
        return torch.stack((c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]), dim=-1)

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.end == "base":
            return geom.q.new_zeros(geom.batch_shape)
        lat = geom.lattice
        end = geom.xc[..., 1:, :, -1] - lat.axis[:, None]  # (..., 2, F)
        return self.c3 * ((end - self.target(lat).transpose(-1, -2)) ** 2).sum((-1, -2))


class Clamped(BoundaryCondition):
    """The thesis's clamp: ``E = C3 Σ_f (θ[f,1]² + φ[f,1]² + θ[f,n]² + φ[f,n]²)``.

    It makes the first and last edges rigid along +x, so the clamped length is
    ``L - r`` and the Euler load tends to ``4π²B/(L-r)²`` (docs/model.md §4).
    ``end``: ``"both"`` (default, as above), ``"base"`` (edge 1 only) or
    ``"far"`` (edge n only)."""

    name = "clamped"

    def __init__(self, c3=C3, end: str = "both"):
        super().__init__()
        self.coefficient("c3", c3, nonnegative=True, label="c3")
        self.end = check_end(end)

    def is_zero(self) -> bool:
        return bool((self.c3 == 0).all())

    def energy(self, geom: Geometry) -> torch.Tensor:
        ends = geom.q[..., :, :, end_edges(self.end)]
        return self.c3 * (ends ** 2).sum((-1, -2, -3))


class ClampedJoint(BoundaryCondition):
    """A fixed tangent ``ê_x`` beyond each end, bent over half a segment:
    ``E = Σ_f (4 B_f / r)(ρ(ê_x, t[f,1]) + ρ(t[f,n], ê_x))``,
    ``ρ(a, b) = |a-b|²/|a+b|²``. ``B_f`` comes from the model's
    :class:`~torchbundle.Bending`; Euler loads converge as O(1/n²).
    ``end``: ``"both"`` (default, as above), ``"base"`` (the ``t[f,1]`` joint
    only) or ``"far"`` (the ``t[f,n]`` joint only)."""

    name = "clamped_joint"

    def __init__(self, end: str = "both"):
        super().__init__()
        self.bending = None  # set by Model.__init__
        self.end = check_end(end)

    def attach(self, bending) -> None:
        # Held outside the module tree: the Bending term is already a child of the model.
        object.__setattr__(self, "bending", bending)

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.bending is None:
            raise ValueError("ClampedJoint needs a Bending term in the same Model")
        th, ph = geom.theta, geom.phi
        idx = end_edges(self.end)
        ends_th, ends_ph = th[..., idx], ph[..., idx]
        zero = torch.zeros_like(ends_th)
        rho = half_angle_ratio(zero, zero, ends_th, ends_ph).sum(-1)  # (..., F)
        b = self.bending.stiffness(geom.lattice)
        return (4.0 / geom.lattice.r) * (b * rho).sum(-1)


def clamp(kind: str = CLAMP, c3=C3, end: str = "both") -> BoundaryCondition:
    """The clamp of the ends ``end``: ``kind="joint"`` (the default, as
    ``bc.clamp``'s) is :class:`ClampedJoint` ``(end)`` (``c3`` unused: its
    stiffness is the model's bending), ``"penalty"`` is the thesis's
    :class:`Clamped` ``(c3, end)``; the kinds are :data:`CLAMPS`
    (torchbundle/defaults.py). The command line's bc options place it
    (``conf/term_catalogue/clamp.yaml``, ``kind: ${bc.clamp}``), so
    ``bc.clamp=penalty`` turns every clamped end of any bc option into the
    thesis's O(1/n) penalty clamp."""
    kind = getattr(kind, "value", kind)  # a config's Enum member
    if kind not in CLAMPS:
        raise ValueError(f"clamp must be one of {CLAMPS}, got {kind!r}")
    return Clamped(c3, end=end) if kind == "penalty" else ClampedJoint(end=end)
