"""``tb.compile(model)``: the energy path through ``torch.compile`` (inductor).

Eager PyTorch spends most of an evaluation of a bundle's energy and gradient
on the overhead of about a hundred small operators and their backward
(experiments/benchmarks/README.md has the per-term split). Inductor fuses them
into a few C++ loops, for the forward and, through AOTAutograd, for the
backward: the gradient is still autograd's, of the same formulas.

Compiling costs tens of seconds the first time for each shape (state shape,
batch size, dtype, device); inductor caches the result on disk
(``TORCHINDUCTOR_CACHE_DIR``, by default under /tmp), so a later process with
the same shapes starts in a few seconds.
"""
from __future__ import annotations

import torch

from .model import Model


RECOMPILE_LIMIT = 64  # distinct (shape, dtype, model structure) graphs per process


class _CompiledEnergy:
    """Holds one ``torch.compile``d energy per model object (a deepcopy, as
    ``Model.select`` makes, compiles its own on first use)."""

    def __init__(self, options: dict):
        self.options = options
        self.owner = None
        self.fn = None
        self.gv_owner = None
        self.gv = None

    def __call__(self, model: Model, q: torch.Tensor) -> torch.Tensor:
        if self.owner != id(model) or self.fn is None:
            self.fn = torch.compile(model._energy_eager, **self.options)
            self.owner = id(model)
        if type(q) is not torch.Tensor:
            # An nn.Parameter (torch.optim.LBFGS) would fail the graph's type guard
            # and recompile; a view of it is a plain tensor with the same autograd.
            q = q.view_as(q)
        return self.fn(q)

    def energy_and_grad(self, model: Model, q: torch.Tensor):
        """Energy (...) and gradient (..., 2, F, n) from one compiled graph:
        ``torch.func.grad_and_value`` traced by dynamo, so forward and backward
        are fused together and skip the autograd engine (about 1.3x faster than
        the compiled forward plus autograd's backward)."""
        if self.gv_owner != id(model) or self.gv is None:
            def total(qq):
                e = model._energy_eager(qq)
                return e.sum(), e

            self.gv = torch.compile(torch.func.grad_and_value(total, has_aux=True), **self.options)
            self.gv_owner = id(model)
        g, (_, e) = self.gv(q)
        return e, g

    def __deepcopy__(self, memo):
        return _CompiledEnergy(dict(self.options))


def compile(model: Model, *, dynamic: bool | None = False, fullgraph: bool = True, mode: str | None = None,
            cpp_wrapper: bool | None = None, **options) -> Model:
    """Make ``model.energy`` (and so ``energy_and_grad`` and every solver) run
    through ``torch.compile``. Returns the same model, changed in place.

    Args:
        model: a :class:`~torchbundle.Model`.
        dynamic: passed to ``torch.compile``. ``False`` (default) specialises
            on the state's shape: fastest, one compile per batch size.
        fullgraph: require one graph, no fallback to eager (the energy path
            has no graph breaks).
        mode: ``torch.compile`` mode (``None``, ``"reduce-overhead"``, ...).
        cpp_wrapper: run the compiled graph from inductor's C++ wrapper
            instead of its Python one. ``None`` (default): on for a model on
            the CPU, where it saves about 10% of an evaluation of the
            thesis-sized bundle (some 70 buffers are allocated per call), at
            the cost of about 10 s more on the first, cold compile.
        **options: inductor options passed as ``torch.compile(options=...)``.

    ``Model.energies`` (the per-term split, for reports) stays eager, and so
    do Hessian-vector products (:func:`~torchbundle.scipy_hessp`), since
    compiled graphs do not support double backward. :func:`uncompile` undoes it.
    """
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    if dynamic not in (None, True, False):
        raise TypeError(f"dynamic must be None, True or False, got {dynamic!r}")
    if not isinstance(fullgraph, bool):
        raise TypeError(f"fullgraph must be True or False, got {fullgraph!r}")
    if cpp_wrapper not in (None, True, False):
        raise TypeError(f"cpp_wrapper must be None, True or False, got {cpp_wrapper!r}")
    if cpp_wrapper is None:
        cpp_wrapper = model.device.type == "cpu"
    if cpp_wrapper:
        options = dict(options, cpp_wrapper=True)
    # Every model's energy_and_grad compiles the same function (torch.func's
    # wrapper), so all models share one dynamo cache: a new model of a shape
    # and dtype seen before reuses its graph (no compile), but the default
    # limit of 8 entries made the ninth distinct (shape, dtype) in a process
    # fail. (isolate_recompiles=True avoids the limit but makes every new
    # model compile again, 0.4 s from inductor's cache: a sweep's Model.select
    # copies would each pay it.)
    kw = dict(dynamic=dynamic, fullgraph=fullgraph, mode=mode, recompile_limit=RECOMPILE_LIMIT)
    if options:
        kw["options"] = options
    model.__dict__["_compiled"] = _CompiledEnergy(kw)
    return model


def uncompile(model: Model) -> Model:
    """Back to the eager energy path. Returns the same model."""
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    model.__dict__.pop("_compiled", None)
    return model


def is_compiled(model: Model) -> bool:
    return isinstance(model, Model) and model.__dict__.get("_compiled") is not None
