"""A ``Model`` assembles a lattice, energy terms and boundary conditions."""
from __future__ import annotations

import copy
from typing import Iterable, Sequence

import numpy as np
import torch
from torch import nn

from ._checks import check_nonnegative, is_integer
from .boundary import BoundaryCondition, ClampedJoint
from .defaults import SCALING
from .energy.base import EnergyTerm, check_scaling
from .energy.bending import Bending
from .geometry import Geometry
from .lattice import Lattice


def _term_label(t: EnergyTerm) -> str:
    return f"term {type(t).__name__} (name {t.name!r})"


def _check_coefficients_fit(terms, dtype: torch.dtype) -> None:
    """A coefficient finite in float64 (where it is validated) but inf in the
    model's dtype (1e39 in float32) would make every energy inf or NaN at a
    finite state: refuse it here, naming the term and the coefficient."""
    if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise TypeError(f"dtype must be a floating torch dtype (torch.float64, torch.float32), got {dtype!r}")
    big = torch.finfo(dtype).max
    for t in terms:
        for c in t.coefficient_names:
            v = getattr(t, c)
            over = ~torch.isfinite(v.detach().to(dtype))  # validated finite in float64: inf only by overflow
            if bool(over.any()):
                bad = v.detach()[over].flatten()[0].item() if v.ndim else v.item()
                raise ValueError(f"{_term_label(t)}: coefficient {t.coefficient_label(c)} = {bad:g} overflows "
                                 f"the model's dtype {dtype} (largest finite {big:.3g}), where it would be inf "
                                 f"and every energy inf or NaN; use dtype=torch.float64 or rescale the problem")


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

    The state ``q`` has shape ``(..., 2, F, n)`` (docs/model.md §1); leading
    dimensions are a batch of scenes, and coefficients given as tensors of
    shape ``(S,)`` give each scene its own value. Without per-scene
    coefficients any batch shape ``(...)`` works, each state a scene of its
    own (a (3, 3, 2, F, n) batch has (3, 3) energies, each that of its state
    alone). With them, ``q`` is ``(S, 2, F, n)`` (one state per scene) or
    ``(2, F, n)`` (one state shared by the S scenes, energies ``(S,)`` and,
    from :meth:`energy_and_grad`, the gradient of their sum); any other
    batch shape, or per-scene coefficients of different lengths, is a
    ``ValueError`` naming the shapes.

    At construction every term is evaluated once (eagerly, on a batch of the
    reference state and a small perturbed state, or of S such states): each
    must return a tensor of the batch shape, in the model's dtype, with a
    gradient path to q (or be constant in q: evaluated again at other
    states it gives the same values), else a ``TypeError``/``ValueError``
    names the term.
    A coefficient that overflows ``dtype`` (1e39 in float32) is a
    ``ValueError`` naming the term and the coefficient.

    The model holds a copy of ``lattice`` in ``dtype``: models built from one
    lattice, and the caller's lattice, keep their own dtype under ``.to``.
    """

    def __init__(self, lattice: Lattice, terms: Sequence[EnergyTerm] = (), boundary=None, *,
                 skip_zero: bool = False, dtype: torch.dtype = torch.float64, scaling: str = SCALING):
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
        _check_coefficients_fit(everything, dtype)
        self.scaling = check_scaling(scaling)
        # a copy: nn.Module.to converts in place, and a lattice shared with another model (or
        # converted later by this one's .to) would change that model's dtype silently
        self.lattice = copy.deepcopy(lattice).to(dtype)
        for t in everything:
            t.set_scaling(self.scaling)
            t.to(dtype)
            t.bind(self.lattice)
        self.terms = nn.ModuleList(everything)
        self.to(dtype)
        self._check_term_outputs()

    # -- construction checks ------------------------------------------------
    def _check_term_outputs(self) -> None:
        """One eager evaluation of every term on a batch of states: the
        reference state and a small perturbed one (or S scenes when the
        coefficients are batched). Each term must return a torch tensor of
        the batch shape, in the model's dtype, with a gradient path to q; a
        term that breaks this (an (F,) energy, a float, a detached value)
        otherwise makes a solver minimise a wrong objective or fail deep in
        autograd."""
        S = self.batch_size()
        batch = (2,) if S is None else (S,)
        gen = torch.Generator().manual_seed(0)
        q = (torch.rand(batch + self.state_shape, generator=gen, dtype=torch.float64) - 0.5) * 0.02
        if batch[0] > 1:
            q[0] = 0.0  # scene 0: the reference state
        q = q.to(dtype=self.dtype, device=self.device).requires_grad_(True)
        with torch.enable_grad():
            geom = Geometry.from_angles(q, self.lattice)
            for t in self.terms:
                try:
                    e = t.energy(geom)
                except Exception as exc:
                    exc.add_note(f"(raised by the energy of {_term_label(t)}, evaluated once when the Model "
                                 f"is built, on a batch of states of shape {tuple(q.shape)})")
                    raise
                self._check_output(t, e, batch)
                if not e.requires_grad:
                    self._check_constant(t, e, q)

    def _check_output(self, t: EnergyTerm, e, batch: tuple) -> None:
        label = _term_label(t)
        if not isinstance(e, torch.Tensor):
            raise TypeError(f"{label}: energy(geom) must return a torch.Tensor of the batch shape, got "
                            f"{type(e).__name__} {e!r}; compute it with torch operations on geom")
        if tuple(e.shape) != batch:
            raise ValueError(f"{label}: energy(geom) must return one value per scene, shape {batch} for states "
                             f"of shape {batch + self.state_shape}, got shape {tuple(e.shape)}; reduce over the "
                             f"trailing (F, n, ...) dimensions only (e.g. .sum((-1, -2)))")
        if e.dtype != self.dtype:
            raise TypeError(f"{label}: energy(geom) must be in the model's dtype {self.dtype}, got {e.dtype}; "
                            f"build tensors from geom (torch.as_tensor(v, dtype=geom.q.dtype)), not float64 "
                            f"defaults")

    def _check_constant(self, t: EnergyTerm, e: torch.Tensor, q: torch.Tensor) -> None:
        """A term without a gradient path to q is accepted only if it is a
        constant (a probe, an offset): evaluated again at other states it
        must give the same values (NaN where NaN). Otherwise it depends on q
        but autograd cannot see how, and every gradient would be wrong."""
        with torch.enable_grad():
            other = t.energy(Geometry.from_angles((q.detach() * -3.0 + 0.05).requires_grad_(True), self.lattice))
        same = isinstance(other, torch.Tensor) and other.shape == e.shape and bool(
            ((other == e) | (other.isnan() & e.isnan())).all())
        if not same:
            raise ValueError(f"{_term_label(t)}: energy(geom) has no gradient path to q (requires_grad is False "
                             f"for a q that requires grad) but changes with q: it was detached, converted to a "
                             f"number, or computed outside autograd (numpy, .item(), torch.no_grad); solvers need "
                             f"autograd's gradient. (A constant term is fine; a term with nothing to penalise can "
                             f"return torchbundle.energy.base.zero_energy(geom).)")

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

    def _check_batch(self, q: torch.Tensor) -> torch.Tensor:
        """q's batch shape against the per-scene coefficients (the energy paths;
        positions depend on no coefficient and take any batch)."""
        S = self.batch_size()
        if S is not None and q.ndim != 3 and q.shape[:-3] != (S,):
            raise ValueError(
                f"q has shape {tuple(q.shape)} (batch shape {tuple(q.shape[:-3])}) but the model's per-scene "
                f"coefficients have S = {S} scenes: give q of shape ({S}, {', '.join(map(str, self.state_shape))}) "
                f"(one state per scene: model.initial_state(list_of_{S}_seeds), or q.expand({S}, ...) for one "
                f"state), or model.select(s) for scene s alone; a single state (2, F, n) is shared by all "
                f"{S} scenes")
        return q

    # -- geometry and energy ------------------------------------------------
    def geometry(self, q: torch.Tensor) -> Geometry:
        return Geometry.from_angles(self.check_state(q), self.lattice)

    def positions(self, q: torch.Tensor) -> torch.Tensor:
        """Nodes (..., F, n+1, 3), for any batch shape (they depend on no coefficient)."""
        return self.geometry(q).x

    def energies(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-term energies, name -> (...)."""
        geom = Geometry.from_angles(self._check_batch(self.check_state(q)), self.lattice)
        return {t.name: t.energy(geom) for t in self.terms}

    def energy(self, q: torch.Tensor) -> torch.Tensor:
        """Total energy (...). After :func:`torchbundle.compile` this runs the
        compiled graph (same values to rounding, see tests/test_performance.py)."""
        compiled = self.__dict__.get("_compiled")
        if compiled is not None:
            return compiled(self, self._check_batch(self.check_state(q)))
        return self._energy_eager(q)

    def _energy_eager(self, q: torch.Tensor) -> torch.Tensor:
        geom = Geometry.from_angles(self._check_batch(self.check_state(q)), self.lattice)
        total = None
        for t in self.terms:
            e = t.energy(geom)
            total = e if total is None else total + e
        if total is None:  # no terms: zero, still a function of q (autograd's gradient is 0)
            return q[..., :0].sum((-1, -2, -3))
        return total.expand(q.shape[:-3]) if total.ndim < q.ndim - 3 else total

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.energy(q)

    def energy_and_grad(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Total energy (...) and its gradient with respect to q (..., 2, F, n)."""
        q = self._check_batch(self.check_state(q)).detach()  # before detach/requires_grad: a list or an int
        compiled = self.__dict__.get("_compiled")             # tensor is a TypeError naming q, not a crash
        if compiled is not None:
            return compiled.energy_and_grad(self, q)
        with torch.enable_grad():
            qq = q.detach().requires_grad_(True)
            e = self.energy(qq)
            if not e.requires_grad:  # every term a constant (Model accepts those): the gradient is zero
                return e.detach(), torch.zeros_like(qq)
            (g,) = torch.autograd.grad(e.sum(), qq)
        return e.detach(), g

    # -- states -------------------------------------------------------------
    def initial_state(self, seed, amplitude: float = 0.05) -> torch.Tensor:
        """Angles uniform in ``[-amplitude, amplitude]`` (docs/model.md §5);
        ``amplitude`` a finite number >= 0 (numpy scalars too).

        ``seed`` is an int (shape (2, F, n)) or a sequence of ints, one scene
        each (shape (S, 2, F, n)). A seed is required: a solve never starts
        from an unseeded state.
        """
        if seed is None:
            raise ValueError("seed is required: initial states are never unseeded (docs/model.md §5)")
        amplitude = check_nonnegative("amplitude", amplitude)
        if isinstance(seed, (list, tuple)) or (isinstance(seed, (torch.Tensor, np.ndarray)) and seed.ndim == 1):
            if len(seed) == 0:
                raise ValueError("seed: an empty sequence gives no scene; give an int or one int per scene")
            if isinstance(seed, torch.Tensor):
                if seed.is_floating_point() or seed.dtype == torch.bool:
                    raise TypeError(f"seed must hold integers, got a tensor of dtype {seed.dtype}")
                seed = seed.tolist()
            return torch.stack([self.initial_state(s, amplitude) for s in seed])
        if not is_integer(seed):
            raise TypeError(f"seed must be an int or a sequence of ints, got {seed!r} ({type(seed).__name__})")
        seed = int(seed)
        if not -2 ** 63 <= seed < 2 ** 64:
            raise ValueError(f"seed must be in [-2**63, 2**64), got {seed}")
        gen = torch.Generator().manual_seed(seed)
        u = torch.rand(self.state_shape, generator=gen, dtype=torch.float64)
        return ((2 * u - 1) * amplitude).to(dtype=self.dtype, device=self.device)

    def reference_state(self, batch: Iterable[int] = ()) -> torch.Tensor:
        return torch.zeros(tuple(batch) + self.state_shape, dtype=self.dtype, device=self.device)

    # -- batches ------------------------------------------------------------
    def batch_size(self) -> int | None:
        """S if some coefficient has a batch dimension, else None.

        With per-scene coefficients, states must have shape (S, 2, F, n);
        without, any batch shape (..., 2, F, n) is a batch of independent
        scenes (the energy of each equals that of the state alone)."""
        S = None
        for t in self.terms:
            buffers = t._buffers  # (getattr through nn.Module costs more than the check itself)
            for c in t._coefficients:
                v = buffers[c] if c in buffers else getattr(t, c)
                if v.ndim == 1:
                    if S is None:
                        S = v.shape[0]
                    elif v.shape[0] != S:
                        self._different_lengths()
        return S

    def _different_lengths(self):
        lengths = {f"{t.name}.{t.coefficient_label(c)}": getattr(t, c).shape[0]
                   for t in self.terms for c in t.coefficient_names if getattr(t, c).ndim == 1}
        raise ValueError(f"coefficients have different batch sizes {sorted(set(lengths.values()))} ({lengths}); "
                         f"every per-scene coefficient tensor must have the same length S (one value per scene)")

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


# -- copies for solving: below the solvers and the studies that need them ----
def grad_buffers(model: Model) -> list[tuple[nn.Module, str, torch.Tensor]]:
    """``(module, name, tensor)`` of every buffer of ``model`` that requires grad."""
    out = []
    for mod in model.modules():
        for name, b in mod._buffers.items():
            if b is not None and b.requires_grad:
                out.append((mod, name, b))
    return out


def detached(model: Model) -> Model:
    """A copy of ``model`` with every buffer detached from autograd (the
    other buffers are shared, not copied): the model to solve with, so that
    no solver's backward pass reaches the coefficients' graph."""
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    memo = {}
    for mod in model.modules():
        for b in mod._buffers.values():
            if b is not None:
                memo[id(b)] = b.detach() if b.requires_grad else b
    return copy.deepcopy(model, memo)
