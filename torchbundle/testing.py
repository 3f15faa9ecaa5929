"""Checks for energy terms, built-in or your own: ``tb.testing``.

The three properties this project tests every built-in term for, as plain
functions that raise :class:`AssertionError` with a message saying what
went wrong, so that a user's pytest checks a custom term in three lines::

    import torchbundle as tb

    def test_my_term():
        tb.testing.assert_gradients(MyTerm(0.3))
        tb.testing.assert_reference_stationary(MyTerm(0.3))
        tb.testing.assert_batched_equals_loop(MyTerm(0.3))

* :func:`assert_gradients`: float64 :func:`torch.autograd.gradcheck` of the
  term's energy on random states (autograd's gradient against central
  finite differences).
* :func:`assert_reference_stationary`: at the straight reference state
  ``q = 0`` (docs/model.md §1) the energy is zero and its gradient vanishes,
  which holds for elastic terms and constraints (bending, springs, pinned,
  clamped, containment), not for loads.
* :func:`assert_batched_equals_loop`: a batch of states ``(S, 2, F, n)``,
  with one coefficient value per scene, gives the same energies ``(S,)`` as
  a loop over the scenes one at a time, so the term never mixes scenes.

Each takes ``lattice=None`` (every small built-in lattice the term's
``supports`` allows: :func:`small_lattices`) or a lattice, or a list of
them. The term is deep-copied for each lattice, so the caller's object is
never bound or modified. A term that needs another one in the model (like
:class:`~torchbundle.ClampedJoint`, which needs :class:`~torchbundle.Bending`)
gets it through ``companions=[...]``; the companions' energy is not checked.

This module is also a pytest plugin (registered by the ``pytest11`` entry
point in ``pyproject.toml``, so installed torchbundle provides it): it
gives the fixture ``bundle_lattice``, parametrised over the small built-in
lattices, and ``bundle_random_state``, a function ``(model, seed) -> q``.
"""
from __future__ import annotations

import copy
from typing import Callable, Iterable, Sequence

import torch
from torch.autograd.gradcheck import GradcheckError

from .boundary import BoundaryCondition, ClampedJoint
from .energy.base import EnergyTerm
from .energy.bending import Bending
from .lattice import AxisymmetricLattice, CartesianLattice, HexagonalLattice, Lattice
from .model import Model

__all__ = ["small_lattices", "random_state", "assert_gradients", "assert_reference_stationary",
           "assert_batched_equals_loop", "check_term"]

KINDS = ("cartesian", "axisymmetric", "triangulated")


def small_lattices() -> dict[str, Lattice]:
    """One small lattice of each built-in kind, kind -> lattice.

    Cartesian 3×3 (one interior filament), axisymmetric 2 rings × 4, and
    the hexagonal patch of 1 ring (7 filaments, triangle cells); all with
    ``n = 4`` edges, so that a gradcheck takes a fraction of a second.
    """
    return {
        "cartesian": CartesianLattice(3, 3, 4, 2.0, width=1.0, height=0.8),
        "axisymmetric": AxisymmetricLattice(2, 4, 4, 2.0, radius=1.0),
        "triangulated": HexagonalLattice(1, 4, 2.0, spacing=0.5),
    }


def random_state(model: Model, seed: int = 0, scale: float = 0.3, batch: Sequence[int] = ()) -> torch.Tensor:
    """Angles uniform in ``[-scale, scale]``, shape ``(*batch, 2, F, n)``, float64, seeded."""
    g = torch.Generator().manual_seed(int(seed))
    shape = tuple(batch) + model.state_shape
    return ((torch.rand(shape, generator=g, dtype=torch.float64) * 2 - 1) * scale).to(model.dtype)


def _check_term(term) -> None:
    if not isinstance(term, EnergyTerm):
        raise TypeError(f"term must be a torchbundle EnergyTerm (a subclass instance), got {type(term).__name__}")


def _lattices(term: EnergyTerm, lattice) -> list[Lattice]:
    if lattice is None:
        supported = [lat for kind, lat in small_lattices().items()
                     if term.supports is None or kind in tuple(term.supports)]
        if not supported:
            raise ValueError(f"lattice: {type(term).__name__}.supports = {tuple(term.supports)!r} names no "
                             f"built-in lattice kind ({', '.join(KINDS)}); pass lattice=...")
        return supported
    lats = [lattice] if isinstance(lattice, Lattice) else list(lattice)
    if not lats or not all(isinstance(lat, Lattice) for lat in lats):
        raise TypeError(f"lattice must be a torchbundle Lattice, a list of them, or None, got {lattice!r}")
    return lats


def _model(term: EnergyTerm, lattice: Lattice, companions: Iterable[EnergyTerm] | None) -> tuple[Model, EnergyTerm]:
    """A float64 model holding a copy of ``term`` (and its companions)."""
    term = copy.deepcopy(term)
    extra = [copy.deepcopy(c) for c in companions] if companions is not None else (
        [Bending(0.3, 2.0)] if isinstance(term, ClampedJoint) else [])
    terms = extra + [term]
    boundary = [t for t in terms if isinstance(t, BoundaryCondition)]
    try:
        model = Model(lattice, [t for t in terms if not isinstance(t, BoundaryCondition)], boundary)
    except (TypeError, ValueError) as exc:
        if "energy(geom)" in str(exc):  # Model's own check of the term's output: shape, dtype, gradient path
            raise AssertionError(str(exc)) from None
        raise
    return model, model.term(term.name)


def _energy_fn(model: Model, name: str, batch_shape) -> Callable:
    def fn(q):
        e = model.energies(q)[name]
        if tuple(e.shape) != tuple(batch_shape):
            raise AssertionError(f"{name}: energy has shape {tuple(e.shape)}, expected one value per scene "
                                 f"{tuple(batch_shape)} for a state of shape {tuple(q.shape)}")
        if e.dtype != torch.float64:
            raise AssertionError(f"{name}: energy has dtype {e.dtype} for a float64 state; keep the state's dtype")
        return e
    return fn


def assert_gradients(term: EnergyTerm, lattice=None, *, seeds: Sequence[int] = (0, 1), scale: float = 0.3,
                     eps: float = 1e-6, atol: float = 1e-7, rtol: float = 1e-6,
                     companions: Iterable[EnergyTerm] | None = None) -> None:
    """Autograd's gradient of ``term`` equals finite differences.

    float64 :func:`torch.autograd.gradcheck` of the term's energy at random
    states ``q`` (angles uniform in ``[-scale, scale]``, one per seed), on
    each lattice. If the term has coefficients of batch shape ``(S,)``, the
    states are ``(S, 2, F, n)``. Also checks that the energy has one value
    per scene and stays float64.

    Raises:
        AssertionError: the gradient is wrong (with gradcheck's report of the
            two Jacobians), or the energy has the wrong shape or dtype.
    """
    _check_term(term)
    for lat in _lattices(term, lattice):
        model, bound = _model(term, lat, companions)
        S = model.batch_size()
        batch = () if S is None else (S,)
        fn = _energy_fn(model, bound.name, batch)
        for seed in seeds:
            q = random_state(model, seed, scale, batch).requires_grad_(True)
            try:
                torch.autograd.gradcheck(fn, (q,), eps=eps, atol=atol, rtol=rtol)
            except GradcheckError as exc:
                raise AssertionError(f"{type(term).__name__} ({bound.name}): autograd's gradient differs from "
                                     f"finite differences on the {lat.kind} lattice (seed {seed}):\n{exc}") from None


def assert_reference_stationary(term: EnergyTerm, lattice=None, *, zero_energy: bool = True, atol: float = 1e-12,
                                companions: Iterable[EnergyTerm] | None = None) -> None:
    """At the straight reference state ``q = 0`` the gradient is zero (and,
    with ``zero_energy``, the energy too): ``|E| <= atol`` and
    ``max |∂E/∂q| <= atol``.

    True of elastic energies measured from the reference state, of
    constraints the reference satisfies and of the axial load (its work is
    zero at ``q = 0`` and has no first-order change there); not of the
    distributed loads (zero energy, but a slope) or of the non-overlap
    penalty (``C1 Σ ω e^{-C2}`` there). ``zero_energy=False`` checks only
    stationarity.

    Raises:
        AssertionError: the energy or the gradient at ``q = 0`` is not zero.
    """
    _check_term(term)
    for lat in _lattices(term, lattice):
        model, bound = _model(term, lat, companions)
        S = model.batch_size()
        batch = () if S is None else (S,)
        q = model.reference_state(batch).requires_grad_(True)
        e = _energy_fn(model, bound.name, batch)(q)
        (g,) = torch.autograd.grad(e.sum(), q, allow_unused=True)
        g = torch.zeros_like(q) if g is None else g
        emax, gmax = e.detach().abs().max().item(), g.abs().max().item()
        if zero_energy and emax > atol:
            raise AssertionError(f"{type(term).__name__} ({bound.name}): energy at the reference state q = 0 is "
                                 f"{emax:.3e} on the {lat.kind} lattice, not 0 (atol={atol:g})")
        if gmax > atol:
            raise AssertionError(f"{type(term).__name__} ({bound.name}): the reference state q = 0 is not "
                                 f"stationary on the {lat.kind} lattice: max |dE/dq| = {gmax:.3e} (atol={atol:g})")


def _vary_coefficients(term: EnergyTerm, S: int) -> EnergyTerm:
    """A copy of ``term`` whose scalar coefficients become ``(S,)`` tensors,
    scene ``s`` scaled by ``1 + 0.25 s``, so that a term which broadcasts a
    coefficient against the wrong dimension is caught."""
    term = copy.deepcopy(term)
    for name in term.coefficient_names:
        v = getattr(term, name)
        if v.ndim == 0:
            setattr(term, name, v * (1 + 0.25 * torch.arange(S, dtype=v.dtype)))
    return term


def assert_batched_equals_loop(term: EnergyTerm, lattice=None, *, batch: int = 3, seed: int = 0, scale: float = 0.3,
                               vary_coefficients: bool = True, rtol: float = 1e-12, atol: float = 1e-13,
                               companions: Iterable[EnergyTerm] | None = None) -> None:
    """A batch of scenes equals a loop over them, energies and gradients.

    Energies ``(S,)`` of a batch of random states ``(S, 2, F, n)`` equal the
    energy of each scene alone (``model.select(s)``, state ``q[s]``), and so
    do the gradients. ``S`` is the term's batch size if a coefficient is
    ``(S,)``, else ``batch``; with ``vary_coefficients`` a term whose
    coefficients are all scalars is also checked with one value per scene.

    Raises:
        AssertionError: some scene's batched energy or gradient differs from
            its own (the term mixes scenes or broadcasts a coefficient wrongly).
    """
    _check_term(term)
    variants = [term]
    if vary_coefficients and term.coefficient_names and all(getattr(term, c).ndim == 0 for c in term.coefficient_names):
        variants.append(_vary_coefficients(term, batch))
    for lat in _lattices(term, lattice):
        for variant in variants:
            model, bound = _model(variant, lat, companions)
            S = model.batch_size() or batch
            q = random_state(model, seed, scale, (S,)).requires_grad_(True)
            e = _energy_fn(model, bound.name, (S,))(q)
            (g,) = torch.autograd.grad(e.sum(), q, allow_unused=True)
            g = torch.zeros_like(q) if g is None else g
            for s in range(S):
                single = model.select(s)
                qs = q[s].detach().clone().requires_grad_(True)
                es = _energy_fn(single, bound.name, ())(qs)
                (gs,) = torch.autograd.grad(es, qs, allow_unused=True)
                gs = torch.zeros_like(qs) if gs is None else gs
                if not torch.allclose(e[s].detach(), es.detach(), rtol=rtol, atol=atol):
                    raise AssertionError(
                        f"{type(term).__name__} ({bound.name}): scene {s} of a batch of {S} has energy "
                        f"{e[s].item():.15g}, alone {es.item():.15g}, on the {lat.kind} lattice"
                        f"{' (one coefficient value per scene)' if variant is not term else ''}: the term mixes "
                        f"scenes or broadcasts a coefficient against the wrong dimension")
                if not torch.allclose(g[s], gs, rtol=1e-10, atol=1e-12):
                    raise AssertionError(
                        f"{type(term).__name__} ({bound.name}): scene {s}'s gradient in a batch of {S} differs "
                        f"from its gradient alone (max diff {(g[s] - gs).abs().max().item():.3e}) on the "
                        f"{lat.kind} lattice: energy of one scene depends on another scene's state")


def check_term(term: EnergyTerm, lattice=None, *, stationary: bool = True,
               companions: Iterable[EnergyTerm] | None = None) -> None:
    """All three checks (the reference-state one only with ``stationary``)."""
    assert_gradients(term, lattice, companions=companions)
    if stationary:
        assert_reference_stationary(term, lattice, companions=companions)
    assert_batched_equals_loop(term, lattice, companions=companions)


# -- pytest plugin ----------------------------------------------------------
try:  # the helpers above need no pytest; the fixtures do
    import pytest
except ImportError:  # pragma: no cover - pytest absent: plain helpers only
    pytest = None

if pytest is not None:

    @pytest.fixture(params=KINDS)
    def bundle_lattice(request) -> Lattice:
        """A small built-in lattice of each kind (cartesian, axisymmetric, triangulated)."""
        return small_lattices()[request.param]

    @pytest.fixture
    def bundle_random_state() -> Callable:
        """``random_state(model, seed=0, scale=0.3, batch=())``: seeded random angles."""
        return random_state
