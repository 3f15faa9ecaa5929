"""A ``Model`` assembles a lattice, energy terms and boundary conditions."""
from __future__ import annotations

import copy
from typing import Iterable, Sequence

import torch
from torch import nn

from .boundary import BoundaryCondition, ClampedJoint
from .energy.base import EnergyTerm, check_scaling
from .energy.bending import Bending
from .geometry import Geometry
from .lattice import Lattice


class Model(nn.Module):
    """Total energy of a bundle, ``E(q) = Σ terms + Σ boundary conditions``.

    Args:
        lattice: a :class:`~torchbundle.Lattice`.
        terms: energy terms (:class:`~torchbundle.EnergyTerm`).
        boundary: one boundary condition or a list of them.
        skip_zero: leave out terms whose coefficients are all zero, so a scene
            computes only what it uses (their energy is then not reported).
        dtype: floating dtype of the reference data (float64 by default).
        scaling: ``"per_length"`` (default): the springs, non-overlap,
            containment, pinch, radial pinch and rotation coefficients are per
            unit length of filament and the springs are the continuum coupling
            (stretch and shear of each neighbour link), so refining ``n`` only
            refines the resolution. ``"thesis"``: the thesis's per-node sums and
            its straight and diagonal springs, for reproducing it. Set here on
            every term, the one place it is chosen; the conversion between the
            two is docs/model-physics.md §1.

    The state ``q`` has shape ``(..., 2, F, n)`` (MODEL.md §1); leading
    dimensions are a batch of scenes, and coefficients given as tensors of
    shape ``(S,)`` give each scene its own value.
    """

    def __init__(self, lattice: Lattice, terms: Sequence[EnergyTerm] = (), boundary=None, *,
                 skip_zero: bool = False, dtype: torch.dtype = torch.float64, scaling: str = "per_length"):
        super().__init__()
        if not isinstance(lattice, Lattice):
            raise TypeError(f"lattice must be a torchbundle Lattice, got {type(lattice).__name__}")
        if isinstance(terms, EnergyTerm):
            terms = [terms]
        if boundary is None:
            boundary = []
        elif isinstance(boundary, EnergyTerm):
            boundary = [boundary]
        terms, boundary = list(terms), list(boundary)
        for t in terms + boundary:
            if not isinstance(t, EnergyTerm):
                raise TypeError(f"terms and boundary must be EnergyTerm objects, got {type(t).__name__}")
        for b in boundary:
            if not isinstance(b, BoundaryCondition):
                raise TypeError(f"boundary must hold boundary conditions (Pinned, Clamped, ClampedJoint), "
                                f"got {type(b).__name__}")
        everything = terms + boundary
        names = [t.name for t in everything]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"terms: each term name may appear once, got duplicates {dup}")
        bending = [t for t in everything if isinstance(t, Bending)]
        for t in everything:
            if isinstance(t, ClampedJoint):
                if not bending:
                    raise ValueError("ClampedJoint needs a Bending term in the model (it bends the end "
                                     "joints with the filaments' B_f)")
                t.attach(bending[0])
        if skip_zero:
            needs_bending = any(isinstance(t, ClampedJoint) for t in everything)
            everything = [t for t in everything
                          if not t.is_zero() or (needs_bending and isinstance(t, Bending))]
        self.scaling = check_scaling(scaling)
        self.lattice = lattice.to(dtype)
        for t in everything:
            t.set_scaling(self.scaling)
            t.to(dtype)
            t.bind(self.lattice)
        self.terms = nn.ModuleList(everything)
        self.to(dtype)

    # -- shapes -------------------------------------------------------------
    @property
    def state_shape(self) -> tuple[int, int, int]:
        return (2, self.lattice.num_filaments, self.lattice.n)

    @property
    def dtype(self) -> torch.dtype:
        return self.lattice.base.dtype

    @property
    def device(self) -> torch.device:
        return self.lattice.base.device

    def check_state(self, q) -> torch.Tensor:
        if not isinstance(q, torch.Tensor):
            raise TypeError(f"q must be a torch.Tensor of shape (..., {', '.join(map(str, self.state_shape))}), "
                            f"got {type(q).__name__}")
        if tuple(q.shape[-3:]) != self.state_shape or q.ndim < 3:
            raise ValueError(f"q must have shape (..., {', '.join(map(str, self.state_shape))}) = "
                             f"(..., 2, F, n) for this lattice, got {tuple(q.shape)}; make one with "
                             f"model.initial_state(seed) or model.reference_state()")
        if not q.is_floating_point():
            raise TypeError(f"q must be a floating-point tensor, got dtype {q.dtype}")
        if q.dtype != self.dtype:
            raise TypeError(f"q has dtype {q.dtype} but the model is {self.dtype}; convert one of them "
                            f"(q.to({self.dtype}) or model.to({q.dtype}))")
        return q

    # -- geometry and energy ------------------------------------------------
    def geometry(self, q: torch.Tensor) -> Geometry:
        return Geometry.from_angles(self.check_state(q), self.lattice)

    def positions(self, q: torch.Tensor) -> torch.Tensor:
        """Nodes (..., F, n+1, 3)."""
        return self.geometry(q).x

    def energies(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-term energies, name -> (...)."""
        geom = self.geometry(q)
        return {t.name: t.energy(geom) for t in self.terms}

    def energy(self, q: torch.Tensor) -> torch.Tensor:
        """Total energy (...). After :func:`torchbundle.compile` this runs the
        compiled graph (same values to rounding, see tests/test_performance.py)."""
        compiled = self.__dict__.get("_compiled")
        if compiled is not None:
            return compiled(self, self.check_state(q))
        return self._energy_eager(q)

    def _energy_eager(self, q: torch.Tensor) -> torch.Tensor:
        geom = self.geometry(q)
        total = None
        for t in self.terms:
            e = t.energy(geom)
            total = e if total is None else total + e
        if total is None:
            return q.new_zeros(q.shape[:-3])
        return total.expand(q.shape[:-3]) if total.ndim < q.ndim - 3 else total

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.energy(q)

    def energy_and_grad(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Total energy (...) and its gradient with respect to q (..., 2, F, n)."""
        compiled = self.__dict__.get("_compiled")
        if compiled is not None:
            return compiled.energy_and_grad(self, self.check_state(q.detach()))
        with torch.enable_grad():
            qq = q.detach().requires_grad_(True)
            e = self.energy(qq)
            (g,) = torch.autograd.grad(e.sum(), qq)
        return e.detach(), g

    # -- states -------------------------------------------------------------
    def initial_state(self, seed, amplitude: float = 0.05) -> torch.Tensor:
        """Angles uniform in ``[-amplitude, amplitude]`` (MODEL.md §5).

        ``seed`` is an int (shape (2, F, n)) or a sequence of ints, one scene
        each (shape (S, 2, F, n)). A seed is required: a solve never starts
        from an unseeded state.
        """
        if seed is None:
            raise ValueError("seed is required: initial states are never unseeded (MODEL.md §5)")
        if isinstance(seed, (list, tuple)) or (isinstance(seed, torch.Tensor) and seed.ndim == 1):
            return torch.stack([self.initial_state(int(s), amplitude) for s in seed])
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"seed must be an int or a sequence of ints, got {seed!r}")
        gen = torch.Generator().manual_seed(int(seed))
        u = torch.rand(self.state_shape, generator=gen, dtype=torch.float64)
        return ((2 * u - 1) * float(amplitude)).to(dtype=self.dtype, device=self.device)

    def reference_state(self, batch: Iterable[int] = ()) -> torch.Tensor:
        return torch.zeros(tuple(batch) + self.state_shape, dtype=self.dtype, device=self.device)

    # -- batches ------------------------------------------------------------
    def batch_size(self) -> int | None:
        """S if some coefficient has a batch dimension, else None."""
        sizes = {getattr(t, c).shape[0] for t in self.terms for c in t.coefficient_names if getattr(t, c).ndim == 1}
        if len(sizes) > 1:
            raise ValueError(f"coefficients have different batch sizes {sorted(sizes)}; every per-scene "
                             f"coefficient tensor must have the same length S (one value per scene)")
        return sizes.pop() if sizes else None

    def select(self, s: int) -> "Model":
        """A copy of this model for scene ``s`` of a batch of coefficients."""
        m = copy.deepcopy(self)
        for t in m.terms:
            for c in t.coefficient_names:
                v = getattr(t, c)
                if v.ndim == 1:
                    setattr(t, c, v[s].clone())
        return m

    def term(self, name: str) -> EnergyTerm | None:
        for t in self.terms:
            if t.name == name:
                return t
        return None
