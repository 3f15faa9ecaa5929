"""The base class of every energy term and boundary condition: the extension point.

Writing your own term
=====================

A term is a subclass of :class:`EnergyTerm` that turns the geometry of a
state into one energy per scene. The worked example is
``experiments/custom_term/confining_tube.py`` (a rigid tube around the
bundle), with its test and a Hydra experiment that places it::

    import torch
    import torchbundle as tb
    from torchbundle.geometry import safe_norm

    class ConfiningTube(tb.EnergyTerm):
        name = "tube"                      # its key in model.energies(q)
        supports = None                    # or ("axisymmetric", "triangulated")

        def __init__(self, c=1.0, radius=1.1):
            super().__init__()             # first: sets up the coefficient registry
            self.coefficient("c", c, nonnegative=True)   # validated buffer, () or (S,)
            self.radius = float(radius)

        def energy(self, geom):            # -> (...), one value per scene
            rho = safe_norm(geom.x[..., 1:, 1:] - geom.lattice.axis)   # (..., F, n)
            return self.c * (torch.relu(rho - self.radius) ** 2).sum((-1, -2))

    model = tb.Model(lattice, [tb.Bending(), ConfiningTube(10.0)], boundary=tb.Pinned())

What a term sees (:class:`~torchbundle.Geometry`), for a state ``q`` of
shape ``(..., 2, F, n)`` (leading dimensions are a batch of scenes):

* ``geom.q`` (..., 2, F, n): angles θ = ``q[..., 0, :, :]``, φ = ``q[..., 1, :, :]``
  (also ``geom.theta``, ``geom.phi``, (..., F, n)); docs/model.md §1;
* ``geom.t`` (..., F, n, 3): unit tangents of the edges;
* ``geom.x`` (..., F, n+1, 3): nodes, ``x[..., f, 0, :] = base[f]`` fixed;
  ``geom.x_after``/``geom.x_before`` (..., F, n, 3): nodes ``k`` and ``k-1``
  of slices ``k = 1..n``;
* the same numbers component-first, what the built-in terms use (each of
  x, y, z a contiguous block, so compiled loops vectorise):
  ``geom.tc``, ``geom.xc``, ``geom.xc_before``, each (..., 3, F, n);
* ``geom.lattice``: buffers ``base`` (F, 3), ``stiff``/``boundary`` (F,) bool,
  ``pairs`` (P, 2), ``cells`` (C, 4|3), ``face_y``/``face_z``/``tangent``,
  ``axis`` (2,), ``ij`` (F, 2), and ``n``, ``r``, ``length``, ``kind``
  (torchbundle/lattice.py). Work from these tensors, not from the
  lattice's class, and the term runs on every lattice, measured ones too.

The contract:

* :meth:`energy` returns shape ``geom.batch_shape`` (``()`` for one state),
  in the state's dtype, computed with differentiable torch operations only.
  Never write a gradient: autograd differentiates the energy, and a
  hand-made backward is exactly what ``tb.testing.assert_gradients`` catches.
  Scenes never mix: reduce over the trailing (F, n, ...) dimensions only.
* Coefficients are constructor arguments registered with
  :meth:`coefficient`: a number or a tensor of shape ``(S,)`` (one value per
  scene of a batch), validated (finite; ``nonnegative`` for stiffnesses) and
  stored as a float64 buffer, so ``model.to(dtype, device)`` moves it and
  ``model.select(s)`` picks scene ``s``. Reduce the per-node quantity to
  ``(...)`` before multiplying by it, or reshape it with :func:`per_scene`
  (``per_scene(self.c, 2)`` broadcasts against (..., F, n)). Never use a
  global or a plain Python float for a coefficient a batch may vary.
  A tensor given with ``requires_grad=True`` is stored as it is (the buffer
  *is* the caller's tensor, or a cast or view of it after ``model.to`` or
  ``model.select``), so energies, and through ``tb.implicit`` equilibria,
  differentiate back to it; a copy of the term (``copy.deepcopy``,
  ``model.select``) shares it instead of cutting the graph.
* ``name`` is the term's key in :meth:`Model.energies
  <torchbundle.Model.energies>`; a model may hold each name once.
* ``supports`` names the lattice kinds (``"cartesian"``, ``"axisymmetric"``,
  ``"triangulated"``) the term makes sense on, ``None`` for any. A model on
  another kind raises ``ValueError("<Term> cannot be used on a ... lattice;
  it supports: ...")`` when the term is bound.
* Reference data that depend on the lattice (rest lengths, reference
  volumes, index tensors) are computed in :meth:`bind`, which
  :class:`~torchbundle.Model` calls once; call ``super().bind(lattice)``
  first (it checks ``supports``), and store them with ``register_buffer``.
  Bad input raises ``ValueError``/``TypeError`` naming the argument.
* :meth:`is_zero` (optional) returns True when the coefficients make the
  term vanish, so ``Model(..., skip_zero=True)`` leaves it out.

Testing it: ``tb.testing`` (torchbundle/testing.py) runs the three checks
this project runs on its own terms, on small lattices of every kind the
term supports::

    def test_tube():
        tb.testing.assert_gradients(ConfiningTube(2.0, radius=1.02))
        tb.testing.assert_reference_stationary(ConfiningTube(2.0))
        tb.testing.assert_batched_equals_loop(ConfiningTube(2.0, radius=1.02))

Placing it from the command line: any term is a Hydra ``_target_`` node in
an experiment's ``terms`` list (``torchbundle/conf/experiment/custom_term.yaml``;
the built-ins are catalogued in ``torchbundle/conf/term_catalogue/``)::

    terms:
      - _target_: mypackage.ConfiningTube
        c: 10.0
"""
from __future__ import annotations

import copy
from typing import Iterable

import torch
from torch import nn

from .._checks import as_coefficient
from ..defaults import SCALINGS  # the one list of scalings (torchbundle/defaults.py)
from ..geometry import Geometry
from ..lattice import Lattice


class EnergyTerm(nn.Module):
    """An energy term: a function of the geometry, one value per scene
    (the module docstring is the guide to writing one).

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
    #: how per-node sums become energies: ``"per_length"`` (coefficients per
    #: unit length of filament, the default) or ``"thesis"`` (the thesis's
    #: per-node sums). :class:`~torchbundle.Model` sets it on every term
    #: before :meth:`bind` (``Model(..., scaling=...)``, the one place it is
    #: chosen); docs/model-physics.md §1.
    scaling: str = "per_length"

    def __init__(self):
        super().__init__()
        self._coefficients: list[str] = []

    def __setattr__(self, name: str, value) -> None:
        super().__setattr__(name, value)
        if name != "training" and not isinstance(value, (torch.Tensor, nn.Module)):
            # A setting that is not a tensor (NonOverlap.signed, a radius) is
            # part of a compiled graph: tb.compile retraces when this changes.
            self.__dict__["settings_version"] = self.__dict__.get("settings_version", 0) + 1

    def coefficient(self, attr: str, value, *, nonnegative: bool | None = None, label: str | None = None) -> None:
        """Register a validated coefficient buffer ``self.<attr>``.

        ``value``: a number or a tensor of shape ``()`` or ``(S,)`` (one value
        per scene); stored as float64, shape ``()`` or ``(S,)``. Raises
        ``TypeError`` for a non-number and ``ValueError`` for a non-finite
        value, a tensor of more than one dimension, or (``nonnegative``) a
        negative one, naming ``label`` (default ``"<Class>.<attr>"``).
        ``nonnegative`` has no default on purpose: a stiffness must say
        ``True`` (a negative one makes the energy unbounded) and a load
        ``False``; leaving it out raises a ``TypeError`` that says so.
        """
        label = label or f"{type(self).__name__}.{attr}"
        if not isinstance(nonnegative, bool):
            raise TypeError(f"{label}: coefficient({attr!r}, ...) needs nonnegative=True (a stiffness or penalty, "
                            f"which must not be negative) or nonnegative=False (a load, of either sign), "
                            f"got {nonnegative!r}")
        self.register_buffer(attr, as_coefficient(label, value, nonnegative))
        self._coefficients.append(attr)
        self.__dict__.setdefault("_coefficient_labels", {})[attr] = label

    def coefficient_label(self, attr: str) -> str:
        """The name error messages give coefficient ``attr`` (its ``label``)."""
        return self.__dict__.get("_coefficient_labels", {}).get(attr, attr)

    def __deepcopy__(self, memo):
        # A buffer that requires grad (a coefficient given as a differentiable
        # tensor) is shared by the copy, not copied: a copy of a leaf would be a
        # new leaf cut from the caller's graph, and a non-leaf cannot be
        # deep-copied at all. Everything else is copied as nn.Module does.
        for b in self._buffers.values():
            if b is not None and b.requires_grad and id(b) not in memo:
                memo[id(b)] = b
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        new.__dict__.update(copy.deepcopy(self.__dict__, memo))
        return new

    @property
    def coefficient_names(self) -> list[str]:
        return list(self._coefficients)

    def set_scaling(self, scaling: str) -> None:
        """Set :attr:`scaling` (``"per_length"`` or ``"thesis"``); called by
        :class:`~torchbundle.Model` before :meth:`bind`."""
        self.scaling = check_scaling(scaling)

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
        """The energy of each scene, shape ``geom.batch_shape`` (``(...)``)."""
        raise NotImplementedError

    def forward(self, geom: Geometry) -> torch.Tensor:
        return self.energy(geom)

    def extra_repr(self) -> str:
        parts = []
        for a in self._coefficients:
            v = getattr(self, a)
            parts.append(f"{a}={v.item():g}" if v.ndim == 0 else f"{a}=<{tuple(v.shape)}>")
        return ", ".join(parts)


def zero_energy(geom: Geometry) -> torch.Tensor:
    """A zero energy of batch shape ``geom.batch_shape`` that is still a
    function of ``q`` (a sum over none of its entries): what a term returns
    when it has nothing to penalise (no pairs, no interior filaments), so
    that autograd and :class:`~torchbundle.Model`'s check of each term's
    gradient path see a zero gradient rather than a constant. Unlike
    ``0 * q.sum()`` it stays 0 at a non-finite ``q``."""
    return geom.q[..., :0].sum((-1, -2, -3))



def check_scaling(scaling) -> str:
    if not isinstance(scaling, str) or scaling not in SCALINGS:
        raise ValueError(f"scaling must be one of {SCALINGS}, got {scaling!r}")
    return scaling


def node_weights(lattice: Lattice, scaling: str) -> torch.Tensor:
    """Weights (n,) of nodes ``k = 1..n`` in a sum over a filament's nodes.

    ``"per_length"``: the trapezoid rule's ``r, ..., r, r/2`` (node 0 is
    fixed, the far-end node ``n`` carries half an edge), so ``Σ_k w_k f_k ->
    ∫_0^L f ds`` with an O(1/n²) error for a smooth ``f`` with ``f(0) = 0``,
    and a coefficient is per unit length. ``"thesis"``: all ones, the
    thesis's per-node sum (docs/model-physics.md §1).
    """
    n, r = lattice.n, lattice.r
    w = torch.ones(n, dtype=torch.float64, device=lattice.base.device)
    if check_scaling(scaling) == "per_length":
        w = w * r
        w[-1] = 0.5 * r
    return w


def slice_weight(lattice: Lattice, scaling: str) -> float:
    """Weight of one slice (between node layers ``k-1`` and ``k``) in a sum over
    slices: the edge length ``r`` for ``"per_length"`` (the midpoint rule), 1
    for ``"thesis"``."""
    return lattice.r if check_scaling(scaling) == "per_length" else 1.0


def per_scene(c: torch.Tensor, extra: int) -> torch.Tensor:
    """A coefficient of batch shape ``(...)`` reshaped to broadcast against a
    tensor with ``extra`` trailing non-batch dimensions."""
    return c.reshape(c.shape + (1,) * extra)
