"""The base class of every energy term and boundary condition."""
from __future__ import annotations

from typing import Iterable

import torch
from torch import nn

from .._checks import as_coefficient
from ..geometry import Geometry
from ..lattice import Lattice


class EnergyTerm(nn.Module):
    """An energy term: a function of the geometry, one value per scene.

    Subclasses set ``name`` (their key in ``Model.energies``), optionally
    ``supports`` (the lattice kinds they make sense on; ``None`` = any), and
    implement :meth:`energy`. Coefficients are registered with
    :meth:`coefficient`, which validates them and makes them buffers of batch
    shape ``()`` or ``(S,)`` so that ``.to()`` moves them and a batch of
    scenes can carry one value each. Reference data that depend on the
    lattice (rest lengths, reference volumes) are computed in :meth:`bind`,
    which :class:`~torchbundle.Model` calls once, and stored as buffers too.
    Gradients come from autograd only: never write one by hand.
    """

    name: str = "term"
    supports: Iterable[str] | None = None

    def __init__(self):
        super().__init__()
        self._coefficients: list[str] = []

    def coefficient(self, attr: str, value, *, nonnegative: bool, label: str | None = None) -> None:
        """Register a validated coefficient buffer ``self.<attr>``."""
        self.register_buffer(attr, as_coefficient(label or f"{type(self).__name__}.{attr}", value, nonnegative))
        self._coefficients.append(attr)

    @property
    def coefficient_names(self) -> list[str]:
        return list(self._coefficients)

    def check_lattice(self, lattice: Lattice) -> None:
        if self.supports is not None and lattice.kind not in tuple(self.supports):
            raise ValueError(
                f"{type(self).__name__} cannot be used on a {lattice.kind} lattice; "
                f"it supports: {', '.join(self.supports)}.")

    def bind(self, lattice: Lattice) -> None:
        """Compute lattice-dependent reference data (buffers). Default: nothing."""
        self.check_lattice(lattice)

    def is_zero(self) -> bool:
        """True when every coefficient that scales this term is zero, so the
        scene can skip it. Subclasses override when it applies."""
        return False

    def energy(self, geom: Geometry) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, geom: Geometry) -> torch.Tensor:
        return self.energy(geom)

    def extra_repr(self) -> str:
        parts = []
        for a in self._coefficients:
            v = getattr(self, a)
            parts.append(f"{a}={v.item():g}" if v.ndim == 0 else f"{a}=<{tuple(v.shape)}>")
        return ", ".join(parts)


def per_scene(c: torch.Tensor, extra: int) -> torch.Tensor:
    """A coefficient of batch shape ``(...)`` reshaped to broadcast against a
    tensor with ``extra`` trailing non-batch dimensions."""
    return c.reshape(c.shape + (1,) * extra)
